"""Output files, written whole or not at all: each under a temporary name beside its place,
renamed there when complete and removed on failure (or, with the command's
:class:`dvr_mi.core.interrupts.Interrupts`, when the process ends on Ctrl-C). The command line, the
viewer and the validator's records write through here."""
from __future__ import annotations

import contextlib
import json
import os
import tempfile

#: The image files a render writes: linear EXR, 8-bit sRGB PNG.
IMAGE_EXTENSIONS = (".exr", ".png")


@contextlib.contextmanager
def replaced_atomically(path, interrupts=None):
    """A temporary file beside ``path`` to write, renamed to ``path`` when the block succeeds
    and removed when it fails (or, with ``interrupts``, when the process ends on Ctrl-C): no
    partial output file, ever."""
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(suffix=os.path.splitext(path)[1], dir=folder)
    os.close(fd)
    try:
        with interrupts.temporary(tmp) if interrupts is not None else contextlib.nullcontext():
            yield tmp
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)      # mkstemp makes it private: give it a normal file's mode
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def srgb8(bmp):
    """A bitmap as 8-bit sRGB (RGB, or Y for one channel): what PNG and GIF frames hold."""
    import mitsuba as mi
    return bmp.convert(mi.Bitmap.PixelFormat.RGB if bmp.channel_count() >= 3 else mi.Bitmap.PixelFormat.Y,
                       mi.Struct.Type.UInt8, srgb_gamma=True)


def write_image(img, path, interrupts=None):
    """Write a rendered image (a tensor or array, linear RGB): EXR as it is, PNG as 8-bit sRGB
    (``path``'s extension, one of :data:`IMAGE_EXTENSIONS`)."""
    import mitsuba as mi
    ext = os.path.splitext(path)[1].lower()
    if ext not in IMAGE_EXTENSIONS:
        raise ValueError(f"'{path}': an image file ends in .png or .exr")
    bmp = mi.Bitmap(img)
    if ext == ".png":
        bmp = srgb8(bmp)
    with replaced_atomically(path, interrupts) as tmp:
        bmp.write(tmp)


def write_text(path, text):
    """Write ``text`` (UTF-8) to ``path``."""
    with replaced_atomically(path) as tmp:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)


def write_json(path, data):
    """Write ``data`` as indented JSON to ``path``."""
    write_text(path, json.dumps(data, indent=1))
