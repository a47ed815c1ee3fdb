"""``dvr-mi``: command-line front end (render scenes with the plugins registered)."""
from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time
import traceback

_LOCATION = re.compile(r"(?:At|While loading) (?:string|file)?\s*\"?(?P<file>[^\"(]+?)\"?\s*\(line (?P<line>\d+), col (?P<col>\d+)\):\s*")
_PLUGIN = re.compile(r'failed to instantiate (?P<kind>\w+) plugin of type "(?P<type>[^"]+)":\s*')
_TRACE_LINE = re.compile(r"^\s+(File \"|\^|~)|^\s{4}")


def innermost(exc):
    """The first exception of a chain (``mi.render`` re-raises what the integrator raised as a
    generic 'custom differentiable operation' error, with the real one as its cause)."""
    seen = set()
    while id(exc) not in seen and (exc.__cause__ or exc.__context__) is not None:
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return exc


def error_line(exc, scene=None):
    """One line for an error while loading or rendering a scene: the scene file and XML line,
    the plugin, and the plugin's own message, without the Python traceback that Mitsuba embeds
    in the text of an exception raised in a Python plugin's constructor.

    >>> error_line(RuntimeError('[parser.cpp:1718] At s.xml (line 23, col 10): failed to instantiate '
    ...     'medium plugin of type "tfmedium": Traceback (most recent call last):\\n  File "x.py", line 1\\n'
    ...     "ParameterError: tfmedium: unknown parameter 'scal'"))
    "s.xml:23:10: medium plugin 'tfmedium': unknown parameter 'scal'"
    """
    text = str(innermost(exc)).strip()
    text = re.sub(r"\[[\w.]+\.cpp:\d+\]\s*", "", text)                   # [parser.cpp:1718]
    where, plugin = "", ""
    m = _LOCATION.search(text)
    if m:
        where = f"{m['file'].strip()}:{m['line']}:{m['col']}: "
        text = text[:m.start()] + text[m.end():]
    m = _PLUGIN.search(text)
    if m:
        plugin = f"{m['kind']} plugin '{m['type']}': "
        text = text[m.end():]
        if text.startswith("Traceback (most recent call last):"):
            lines = [l for l in text.splitlines()[1:] if l.strip() and not _TRACE_LINE.match(l)]
            text = "\n".join(lines)
            text = re.sub(r"^\w+(Error|Exception|Warning): ", "", text)   # ParameterError: ...
        if text.startswith(f"{m['type']}: "):
            text = text[len(m["type"]) + 2:]
    if not where and scene:
        where = f"{scene}: "
    return (where + plugin + " ".join(text.split("\n"))).strip()


def fail(exc, args, scene=None):
    """Exit with the error's one line (and, with --verbose, the full traceback and text)."""
    if getattr(args, "verbose", False):
        traceback.print_exception(exc)
    raise SystemExit(f"dvr-mi: {error_line(exc, scene)}")


def _defines(pairs):
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise SystemExit(f"dvr-mi: -D expects key=value, got '{pair}'")
        key, value = pair.split("=", 1)
        out[key.strip()] = value
    return out


def write_image(img, path):
    """Write a rendered tensor: linear EXR (``.exr``) or sRGB 8-bit PNG (``.png``). The file is
    written under a temporary name and renamed, so a failure leaves no partial file."""
    import mitsuba as mi
    ext = os.path.splitext(path)[1].lower()
    if ext not in (".exr", ".png"):
        raise SystemExit(f"dvr-mi: output '{path}': unsupported extension '{ext}'; use .exr or .png")
    bmp = mi.Bitmap(img)
    if ext == ".png":
        bmp = bmp.convert(mi.Bitmap.PixelFormat.RGB if bmp.channel_count() >= 3 else mi.Bitmap.PixelFormat.Y,
                          mi.Struct.Type.UInt8, srgb_gamma=True)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=ext, dir=folder)
    os.close(fd)
    try:
        bmp.write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def cmd_render(args):
    import dvr_mi  # noqa: F401  (LLVM check, plugin registration)
    import drjit as dr
    import mitsuba as mi

    if not os.path.isfile(args.scene):
        raise SystemExit(f"dvr-mi: scene file '{args.scene}' not found")
    try:
        mi.set_variant(args.variant)
    except Exception as e:
        raise SystemExit(f"dvr-mi: cannot use variant '{args.variant}': {e}")
    defines = _defines(args.define)
    t0 = time.perf_counter()
    try:
        scene = mi.load_file(args.scene, **defines)
    except Exception as e:
        fail(e, args, args.scene)
    t1 = time.perf_counter()
    try:
        img = mi.render(scene, spp=args.spp or 0, seed=args.seed)
        dr.eval(img)
    except Exception as e:
        fail(e, args, args.scene)
    dr.sync_thread()
    t2 = time.perf_counter()
    for out in args.output:
        write_image(img, out)
        print(f"wrote {out}")
    print(f"load {t1 - t0:.2f} s, render {t2 - t1:.2f} s ({args.variant}, "
          f"{img.shape[1]}x{img.shape[0]})")
    return 0


def cmd_validate(args):
    import dvr_mi  # noqa: F401
    from dvr_mi.validation.runner import main as run_validation
    return run_validation(args)


def main(argv=None):
    ap = argparse.ArgumentParser(prog="dvr-mi", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    r = sub.add_parser("render", help="render a Mitsuba scene XML with the dvr-mi plugins")
    r.add_argument("scene")
    r.add_argument("-o", "--output", action="append", required=True,
                   help="output image, .exr (linear) or .png (sRGB); repeat for both")
    r.add_argument("--spp", type=int, default=0, help="samples per pixel (default: the scene's)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--variant", default="llvm_ad_rgb")
    r.add_argument("-D", "--define", action="append", metavar="KEY=VALUE",
                   help="fill an XML <default name=KEY>")
    r.add_argument("-v", "--verbose", action="store_true",
                   help="on an error, print the full traceback, not only its one-line summary")
    r.set_defaults(func=cmd_render)
    v = sub.add_parser("validate", help="run the physics validator and write its report")
    g = v.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="small studies, < 3 minutes (default)")
    g.add_argument("--full", action="store_true", help="the studies behind the README's numbers")
    v.add_argument("--out", default="build/validation", help="report folder (default: build/validation)")
    v.set_defaults(func=cmd_validate)
    args = ap.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
