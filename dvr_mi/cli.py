"""``dvr-mi``: command-line front end (render scenes with the plugins registered)."""
from __future__ import annotations

import argparse
import contextlib
import faulthandler
import os
import sys
import tempfile
import time
import traceback
import warnings

from .core import outputs
from .core.errors import error_line
from .core.outputs import IMAGE_EXTENSIONS, replaced_atomically, srgb8
from .render.camera import VIEWS
from .core.interrupts import Interrupts, caused_by_interrupt, interruptible
from .core.progress import Progress
import re


def progress_for(what, args):
    """The progress line of a command: on a terminal's stderr unless ``--quiet``."""
    return Progress(what, enabled=False if getattr(args, "quiet", False) else None)


def fail(exc, args, scene=None):
    """Exit with the error's one line (and, with --verbose, the full traceback and text); Ctrl-C
    wrapped in another error is Ctrl-C."""
    if caused_by_interrupt(exc):
        raise KeyboardInterrupt from None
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


def write_image(img, path, interrupts=None):
    """:func:`dvr_mi.core.outputs.write_image`, or exit with the CLI's line for another extension."""
    ext = os.path.splitext(path)[1].lower()
    if ext not in IMAGE_EXTENSIONS:
        raise SystemExit(f"dvr-mi: output '{path}': unsupported extension '{ext}'; use .exr or .png")
    outputs.write_image(img, path, interrupts)


def cmd_render(args, handed=None):
    """``dvr-mi render SCENE``; ``handed``: (the volume, its path) that the scene was written for,
    read already (:func:`cmd_render_volume`)."""
    import dvr_mi  # noqa: F401  (LLVM check, plugin registration)
    import drjit as dr
    import mitsuba as mi

    if not is_scene(args.scene):
        return cmd_render_volume(args)
    if args.preset or args.save_scene or args.placement or args.series or args.frame is not None or \
            args.component is not None:
        raise SystemExit("dvr-mi: --preset, --placement, --series, --frame, --component and --save-scene apply to a "
                         f"volume file, not to a scene ('{args.scene}' sets its own)")
    if not os.path.isfile(args.scene):
        raise SystemExit(f"dvr-mi: scene file '{args.scene}' not found")
    use_variant(args.variant)
    defines = _defines(args.define)
    move = camera_move(args)
    if args.bricks or args.orbit or args.sweep:
        return cmd_render_distributed(args, defines, move)
    t0 = time.perf_counter()
    try:
        if handed is None:
            scene = mi.load_file(args.scene, **defines)
        else:                                   # its tfmedium takes the volume, not the file again
            from .media.handoff import load_scene
            scene = load_scene(args.scene, *handed, defines)
        move.apply(scene)
    except Exception as e:
        fail(e, args, args.scene)
    t1 = time.perf_counter()
    try:
        with progress_for("render", args) as progress:
            img = render_scene(scene, args.spp or 0, args.seed, progress)
    except Exception as e:
        fail(e, args, args.scene)
    dr.sync_thread()
    t2 = time.perf_counter()
    for out in args.output:
        write_image(img, out, args.interrupts)
        print(f"wrote {out}")
    print(f"load {t1 - t0:.2f} s, render {t2 - t1:.2f} s ({args.variant}, "
          f"{img.shape[1]}x{img.shape[0]})")
    return 0


def use_variant(variant):
    """``mi.set_variant(variant)``, or exit with one line saying why not (a CUDA variant on a
    machine where Dr.Jit finds no CUDA driver or device, a variant Mitsuba was not built with)."""
    import drjit as dr
    import mitsuba as mi
    if variant.startswith("cuda") and variant in mi.variants() and not dr.has_backend(dr.JitBackend.CUDA):
        raise SystemExit(f"dvr-mi: --variant {variant}: Dr.Jit finds no CUDA driver or GPU on this machine; "
                         "use an LLVM variant (llvm_ad_rgb, llvm_ad_mono, llvm_ad_spectral), which runs on the CPU")
    try:
        mi.set_variant(variant)
    except Exception as e:                          # noqa: BLE001 (its message is the reason)
        raise SystemExit(f"dvr-mi: cannot use variant '{variant}': {str(e).splitlines()[0]}") from None


def render_scene(scene, spp, seed, progress):
    """The scene's frame (evaluated): a ``dvr`` integrator's in parts where a progress line is
    shown, reporting each to ``progress`` (:meth:`dvr_mi.render.integrator.DVRIntegrator.render_parts`:
    the image ``mi.render`` gives, bit for bit); else in one launch."""
    import drjit as dr
    import mitsuba as mi
    integrator = scene.integrator()
    if hasattr(integrator, "render_parts") and getattr(progress, "enabled", True):
        img = integrator.render_parts(scene, seed=seed, spp=spp, progress=progress)
    else:
        img = mi.render(scene, spp=spp, seed=seed)
    dr.eval(img)
    return img


def camera_move(args):
    """The :class:`dvr_mi.render.camera.CameraMove` of ``--view``, ``--azimuth``, ``--elevation`` and
    ``--zoom`` (checked here, before anything loads)."""
    from .render.camera import CameraMove
    try:
        return CameraMove(args.view, args.azimuth, args.elevation, args.zoom)
    except ValueError as e:
        raise SystemExit(f"dvr-mi: --{e}") from None


def is_scene(path):
    """A Mitsuba scene file (``.xml``), not a volume."""
    return path.lower().endswith(".xml")


def cmd_render_volume(args):
    """``dvr-mi render VOLUME``: the volume in a scene of its own (:mod:`dvr_mi.volumes.scene`),
    with the transfer function of ``--preset`` (default ``auto``)."""
    from .classification.transfer_function import TransferFunctionError
    from .volumes.files import Pick, VolumeFileError, load_volume
    from .volumes.scene import write_scene
    from .classification import presets
    for out in args.output:
        if os.path.splitext(out)[1].lower() not in (".exr", ".png"):
            raise SystemExit(f"dvr-mi: output '{out}': unsupported extension; use .exr or .png")
    camera_move(args)                                       # its errors before a long load
    try:
        presets.known(args.preset or "auto")
    except TransferFunctionError as e:
        raise SystemExit(f"dvr-mi: {e}")
    if args.save_scene and not is_scene(args.save_scene):
        raise SystemExit(f"dvr-mi: --save-scene '{args.save_scene}': a scene file ends in .xml")
    try:
        pick = Pick.of(args.frame, args.component)
        vol = load_volume(args.scene, args.series, pick)
    except VolumeFileError as e:
        raise SystemExit(f"dvr-mi: {e}")
    thin = [n for n in vol.resolution if n == 1]
    if len(thin) == 1:
        size = "x".join(str(n) for n in vol.resolution if n != 1)
        print(f"dvr-mi: note: {args.scene} is one slice (a 2-D image of {size} pixels): rendered as a slab one "
              "voxel thick, seen from the side its normal points to", file=sys.stderr)
    misfit = presets.misfit(args.preset or "auto", vol)
    if misfit:
        print(f"dvr-mi: warning: {args.scene}: {misfit}", file=sys.stderr)
    with tempfile.TemporaryDirectory() as folder:
        xml = args.save_scene or os.path.join(folder, "scene.xml")
        os.makedirs(os.path.dirname(os.path.abspath(xml)), exist_ok=True)
        try:
            write_scene(args.scene, vol, args.preset or "auto", xml, args.placement or "file", series=args.series,
                        pick=pick)
        except (TransferFunctionError, ValueError) as e:
            raise SystemExit(f"dvr-mi: volume file '{args.scene}': {e}")
        if args.save_scene:
            print(f"wrote {xml}")
        volume, saved = args.scene, args.save_scene
        scene_args = argparse.Namespace(**{**vars(args), "scene": xml, **dict.fromkeys(
            ("preset", "placement", "save_scene", "series", "frame", "component"))})
        try:
            return cmd_render(scene_args, (vol, volume))
        except SystemExit as e:                 # name the volume, not a scene file the user never saw
            raise SystemExit(str(e) if saved else str(e).replace(xml, f"{volume} (in its scene)")) from None


def cmd_info(args):
    """``dvr-mi info VOLUME``: what the file holds and where it lies."""
    from .volumes.info import describe
    from .volumes.files import Pick, VolumeFileError, load_volume
    if not 1 <= args.bins <= 1000:
        raise SystemExit(f"dvr-mi: --bins must lie in [1, 1000], got {args.bins}")
    try:
        print(describe(load_volume(args.volume, args.series, Pick.of(args.frame, args.component)), bins=args.bins))
    except VolumeFileError as e:
        raise SystemExit(f"dvr-mi: {e}")
    return 0


def numbered(path, i):
    """``frame.png`` -> ``frame_0003.png``."""
    stem, ext = os.path.splitext(path)
    return f"{stem}_{i:04d}{ext}"


def named(path, key, value):
    """``frame.png``, a sweep's ``shading=phong`` -> ``frame_shading-phong.png`` (characters a
    file name should not hold become ``_``).

    >>> named("out/f.png", "tf", "tf/a b.json")
    'out/f_tf-tf_a_b.json.png'
    """
    stem, ext = os.path.splitext(path)
    return f"{stem}_{re.sub(r'[^A-Za-z0-9.+-]', '_', key)}-{re.sub(r'[^A-Za-z0-9.+-]', '_', value)}{ext}"


def write_animation(frames, path, seconds=4.0, interrupts=None):
    """An animated GIF of sRGB frames (``path`` .gif), written under a temporary name."""
    import mitsuba as mi
    import numpy as np
    from PIL import Image
    images = [Image.fromarray(np.array(srgb8(mi.Bitmap(np.ascontiguousarray(img[..., :3]))))) for img in frames]
    with replaced_atomically(path, interrupts) as tmp:
        images[0].save(tmp, save_all=True, append_images=images[1:], loop=0,
                       duration=max(20, int(1000 * seconds / len(images))))


def cmd_render_distributed(args, defines, move):
    """--bricks (sort-last, the bricks resident on the workers), --orbit / --sweep (frames), on Dask."""
    from .distributed.cluster import DistributedRenderError, render_frames
    if args.orbit and args.sweep:
        raise SystemExit("dvr-mi: use --orbit or --sweep, not both")
    if (args.bricks or 0) < 0 or (args.orbit or 0) < 0 or (args.workers or 0) < 0:
        raise SystemExit("dvr-mi: --bricks, --orbit and --workers must be >= 1")
    warnings.showwarning = lambda message, *_: print(f"dvr-mi: note: {message}", file=sys.stderr)
    t0 = time.perf_counter()
    cluster = args.scheduler or args.workers         # an address, else a number of local workers
    options = dict(spp=args.spp or 0, seed=args.seed, variant=args.variant, defines=defines)
    frames = frame_list(args)
    what = "orbit" if args.orbit else "sweep" if args.sweep else "bricks"
    try:
        with progress_for(what, args) as progress:
            if args.bricks:
                images = bricked_frames(args, frames, cluster, options, move, progress)
            else:
                images = render_frames(args.scene, frames, cluster, move, progress, **options)
    except DistributedRenderError as e:            # one line already; the worker's error is its cause
        if args.verbose:
            traceback.print_exception(e)
        line = str(e) if str(e).startswith(args.scene) else f"{args.scene}: {e}"
        raise SystemExit(f"dvr-mi: {line}")
    except Exception as e:                          # a volume file, the scene
        fail(e, args, args.scene)
    img = images[0]
    if args.bricks and not (args.orbit or args.sweep):
        for out in args.output:
            write_image(img, out, args.interrupts)
            print(f"wrote {out}")
        print(f"{args.bricks} bricks, {time.perf_counter() - t0:.2f} s ({img.shape[1]}x{img.shape[0]})")
        return 0
    for out in args.output:
        names = [named(out, *next(iter(d.items()))) if d else numbered(out, i) for i, (d, _) in enumerate(frames)]
        for img, name in zip(images, names):
            write_image(img, name, args.interrupts)
        print(f"wrote {names[0]} .. {names[-1]}" if len(names) > 1 else f"wrote {names[0]}")
    if args.orbit:
        gif = os.path.splitext(args.output[0])[0] + ".gif"
        write_animation(images, gif, interrupts=args.interrupts)
        print(f"wrote {gif}")
    print(f"{len(images)} frames, {time.perf_counter() - t0:.2f} s")
    return 0


def frame_list(args):
    """The frames of --orbit / --sweep: [(XML defaults to set, orbit angle or None)]; one frame
    (the scene as it is) without either."""
    from .render.camera import orbit_angles
    if args.orbit:
        return [({}, a) for a in orbit_angles(args.orbit)]
    if not args.sweep:
        return [({}, None)]
    if "=" not in args.sweep:
        raise SystemExit(f"dvr-mi: --sweep expects KEY=V1,V2,..., got '{args.sweep}'")
    key, values = args.sweep.split("=", 1)
    values = [v.strip() for v in values.split(",") if v.strip()]
    if not key.strip() or not values:
        raise SystemExit(f"dvr-mi: --sweep expects KEY=V1,V2,..., got '{args.sweep}'")
    if len(set(values)) < len(values):
        raise SystemExit(f"dvr-mi: --sweep '{args.sweep}': a value appears twice (each names its frame's file)")
    return [({key.strip(): v}, None) for v in values]


def bricked_frames(args, frames, cluster, options, move, progress):
    """The frames, each rendered in --bricks bricks on one cluster: an orbit loads each brick once
    (the camera turns on the workers), a sweep loads them once per value (a default may change
    anything, the volume file included)."""
    from .distributed.bricked import BrickedRenderer, splittable
    from .distributed.cluster import cluster_client, render_frames
    if not splittable(args.scene, options["defines"]):
        return render_frames(args.scene, frames, cluster, move, progress, **options)
    defines = options.pop("defines")
    images = []
    with cluster_client(cluster) as client:
        sweeps = [d for d, _ in frames] if args.sweep else [{}]
        for extra in sweeps:
            with BrickedRenderer(args.scene, args.bricks, client, defines={**defines, **extra}, **options) as r:
                for d, angle in (frames if not args.sweep else [(extra, None)]):
                    r.set_camera(angle=angle, move=move)
                    images.append(r.render(progress=lambda done, total, unit, k=len(images):
                                           progress(k * total + done, len(frames) * total, unit)))
    return images


def add_volume_choice(parser):
    """``--frame`` and ``--component``: which 3-D volume of a 4-D or multi-component file."""
    parser.add_argument("--frame", type=int, default=None, metavar="T",
                        help="a 4-D file (a time series): the frame to read, from 0")
    parser.add_argument("--component", default=None, metavar="C",
                        help="a file of several values per voxel (vectors, colours): the component to read, from 0, "
                             "or 'magnitude' (their Euclidean norm)")


def cmd_validate(args):
    import dvr_mi  # noqa: F401
    from dvr_mi.validation.runner import main as run_validation
    return run_validation(args)


def main(argv=None):
    """The command line (``argv``: its words, default sys.argv); returns the exit status. A crash
    in a library's native code (a segmentation fault) prints the Python stack of every thread on
    stderr before the process ends, for a bug report."""
    if not faulthandler.is_enabled() and sys.__stderr__ is not None:
        with contextlib.suppress(ValueError, OSError):   # no descriptor to write to
            faulthandler.enable(sys.__stderr__)
    args = parser().parse_args(argv)
    args.interrupts = Interrupts()
    return interruptible(args.func, args, interrupts=args.interrupts)


def parser():
    """The argument parser of ``dvr-mi`` and its commands."""
    ap = argparse.ArgumentParser(prog="dvr-mi", description=__doc__)
    sub = ap.add_subparsers(dest="command", required=True)
    add_render(sub)
    i = sub.add_parser("info", help="print a volume file's shape, spacing, placement, units, value range "
                                    "and histogram")
    i.add_argument("volume")
    i.add_argument("--bins", type=int, default=24, help="histogram bins (default 24)")
    i.add_argument("--series", default=None, metavar="UID", help="a DICOM folder's series to describe")
    add_volume_choice(i)
    i.set_defaults(func=cmd_info)
    add_view(sub)
    v = sub.add_parser("validate", help="run the physics validator and write its report")
    g = v.add_mutually_exclusive_group()
    g.add_argument("--quick", action="store_true", help="small studies, < 3 minutes (default)")
    g.add_argument("--full", action="store_true", help="the studies behind the README's numbers")
    v.add_argument("--out", default="build/validation", help="report folder (default: build/validation)")
    v.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run each study as a task on the Dask cluster at ADDRESS (its renders on the workers)")
    v.add_argument("-q", "--quiet", action="store_true", help="no progress line (there is none off a terminal)")
    v.set_defaults(func=cmd_validate)
    return ap


def add_cluster_options(parser, bricks_help):
    """--bricks (``bricks_help``), --workers and --scheduler: where a command runs on Dask."""
    parser.add_argument("--bricks", type=int, default=0, metavar="N", help=bricks_help)
    parser.add_argument("--workers", type=int, default=0, metavar="K",
                        help="worker processes of the local Dask cluster (default: the core count)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="a running Dask scheduler to use instead of a local cluster")


def add_view(sub):
    """The ``view`` command's arguments."""
    w = sub.add_parser("view", help="the browser viewer: orbit, edit the transfer function, converge to a "
                                    "certified frame")
    w.add_argument("scene", metavar="SCENE_OR_VOLUME", help="a scene .xml (with a tfmedium), or a volume file "
                                                             "(every format render reads)")
    w.add_argument("--preset", default=None, metavar="NAME",
                   help="a volume's transfer function to start from: auto (the default), ct-bone, ct-soft-tissue, "
                        "ct-lung, ct-skin, mr-default")
    w.add_argument("-D", "--define", action="append", metavar="KEY=VALUE", help="fill an XML <default name=KEY>")
    w.add_argument("--port", type=int, default=0, help="the port to serve on (default: a free one)")
    w.add_argument("--host", default="127.0.0.1",
                   help="the address to serve on (default 127.0.0.1: this machine only; the viewer has no "
                        "authentication)")
    w.add_argument("--no-browser", action="store_true", help="print the URL only; do not open a browser")
    w.add_argument("--fps", type=float, default=20.0, help="the frame rate to hold while dragging (default 20)")
    w.add_argument("--variant", default="llvm_ad_rgb")
    add_cluster_options(w, "keep the volume in N bricks resident on Dask workers, each frame composited from their "
                           "pixel rectangles (a volume larger than one process's memory)")
    add_volume_choice(w)
    w.set_defaults(func=cmd_view)


def cmd_view(args):
    """``dvr-mi view``: load (errors are the one line, before any server starts), then serve."""
    import dvr_mi  # noqa: F401
    from .classification.transfer_function import TransferFunctionError
    from .volumes.files import VolumeFileError
    from .viewer.scene_file import SceneFileError
    from .viewer.view import ViewerError
    if not (0 <= args.port <= 65535):
        raise SystemExit(f"dvr-mi: --port {args.port}: a port is from 0 (any free one) to 65535")
    if not (1.0 <= args.fps <= 120.0):
        raise SystemExit(f"dvr-mi: --fps {args.fps}: from 1 to 120 frames per second")
    if args.preset is not None:
        from .classification import presets
        try:
            presets.known(args.preset)
        except TransferFunctionError as e:
            raise SystemExit(f"dvr-mi: {e}")
    if args.bricks < 0 or args.workers < 0 or ((args.workers or args.scheduler) and not args.bricks):
        raise SystemExit("dvr-mi: --bricks N must be >= 1; --workers K (>= 1) and --scheduler apply with --bricks N "
                         "(the viewer on resident bricks)")
    use_variant(args.variant)
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        print(f"dvr-mi: warning: serving on {args.host}: anyone who can reach this address can use the viewer "
              "(it has no authentication) and write files where it runs", file=sys.stderr)
    from .viewer.page import prepare, serve_view
    from .viewer.sources import Bricks
    bricks = Bricks(args.bricks, args.scheduler or args.workers or None) if args.bricks else None
    try:
        view = prepare(args.scene, preset=args.preset, defines=_defines(args.define), frame=args.frame,
                       component=args.component, bricks=bricks)
    except (VolumeFileError, SceneFileError, ViewerError, TransferFunctionError) as e:
        raise SystemExit(f"dvr-mi: {e}")
    except Exception as e:                          # noqa: BLE001 (Mitsuba's load errors: their one line)
        fail(e, args, args.scene if is_scene(args.scene) else None)
    return serve_view(view, port=args.port, host=args.host, open_browser=not args.no_browser, fps=args.fps,
                      interrupts=args.interrupts)


def add_render(sub):
    """The ``render`` command's arguments."""
    r = sub.add_parser("render", help="render a Mitsuba scene XML with the dvr-mi plugins, or a volume file "
                                      "in a scene made for it")
    r.add_argument("scene", metavar="SCENE_OR_VOLUME",
                   help="a scene .xml, or a volume: DICOM folder or file, .nrrd/.nhdr, .mha/.mhd, .vti, .nii(.gz), "
                        ".inv3, .npy, .vol, .zarr")
    r.add_argument("-o", "--output", action="append", required=True,
                   help="output image, .exr (linear) or .png (sRGB); repeat for both")
    r.add_argument("--spp", type=int, default=0, help="samples per pixel (default: the scene's)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--variant", default="llvm_ad_rgb")
    r.add_argument("-D", "--define", action="append", metavar="KEY=VALUE",
                   help="fill an XML <default name=KEY>")
    r.add_argument("-v", "--verbose", action="store_true",
                   help="on an error, print the full traceback, not only its one-line summary")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress line (there is none off a terminal)")
    c = r.add_argument_group("camera", "moves of the scene's camera about the volume's centre and the scene's up "
                                       "axis, in this order (every mode; --orbit starts from the view they give)")
    c.add_argument("--view", default=None, choices=VIEWS,
                   help="an axis view at the camera's distance: front is the side the scene's camera looks from "
                        "(a volume file's anterior, RAS +y), right = front x up (the patient's right, +x), top "
                        "the up axis (superior, +z)")
    c.add_argument("--elevation", type=float, default=0.0, metavar="DEG", help="turn the camera up by DEG degrees")
    c.add_argument("--azimuth", type=float, default=0.0, metavar="DEG",
                   help="turn the camera about the up axis by DEG degrees (counter-clockwise seen from above)")
    c.add_argument("--zoom", type=float, default=1.0, metavar="F",
                   help="move the camera F times closer to the volume's centre (F < 1: farther)")
    add_cluster_options(r, "render the scene's tfmedium volume file in N bricks on Dask (sort-last, each brick "
                           "loaded once on its worker; with --orbit or --sweep)")
    r.add_argument("--orbit", type=int, default=0, metavar="N",
                   help="render a turntable of N frames on Dask (numbered images and a .gif)")
    r.add_argument("--sweep", default=None, metavar="KEY=V1,V2,...",
                   help="render one frame per value of the XML default KEY on Dask")
    r.add_argument("--preset", default=None, metavar="NAME",
                   help="a volume's transfer function: auto (from its histogram, the default), ct-bone, "
                        "ct-soft-tissue, ct-lung, ct-skin, mr-default")
    r.add_argument("--placement", default=None, choices=("file", "centred"),
                   help="a volume's place: where the file puts it (default) or centred on the origin")
    r.add_argument("--series", default=None, metavar="UID",
                   help="a DICOM folder of several series: the SeriesInstanceUID of the one to render")
    add_volume_choice(r)
    r.add_argument("--save-scene", default=None, metavar="FILE.xml",
                   help="keep the scene made for a volume (and its transfer function) to edit or render again")
    r.set_defaults(func=cmd_render)


if __name__ == "__main__":
    sys.exit(main())
