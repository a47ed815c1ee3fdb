"""The browser viewer (``dvr-mi view``): a volume or scene on a page, steered by the mouse, with a
transfer-function editor, and frames that converge to a certified one when the mouse stops.

* :mod:`.view`: :class:`~.view.View`, the object that prepares a frame: the scene,
  its camera, transfer function and render settings, the frozen renderers of each frame size,
  and Save scene / Save image. No web code.
* :mod:`.frames`: :class:`~.frames.FrameLoop`, the render thread: newest input wins, the
  interactive size chosen from the measured frame time, then the still frames (full size, more
  samples, the certified ``split`` frame).
* :mod:`.page`: the trame page (its image area streamed by trame-rca, the editor, the
  controls, the status line) and :func:`~.page.serve`.

It imports the renderer's modules; nothing of the renderer imports it.
"""
from __future__ import annotations


def __getattr__(name):
    """``dvr_mi.viewer.Viewer`` (:class:`dvr_mi.viewer.page.Viewer`, the viewer served from a
    thread: Python, Jupyter), imported with trame when first used."""
    if name == "Viewer":
        from .page import Viewer
        return Viewer
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def view(source, **options):
    """Serve the viewer of ``source`` (a volume file or a scene ``.xml``) and block until Ctrl-C
    (``options``: those of :func:`dvr_mi.viewer.page.serve`)."""
    from .page import serve
    return serve(source, **options)
