"""The validator's studies: each a run(mode, progress, out_dir) with verdicts, and a count(mode) of its steps."""
