"""What every part of dvr-mi uses: kernel constants read from memory, one-line errors of a
scene, typed plugin properties, files written whole or not at all, Ctrl-C for commands and
progress lines. Imports nothing of dvr-mi."""
