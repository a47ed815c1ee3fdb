"""The shipped scenes, installed as ``dvr_mi.scenes``: :func:`path` names a scene's file from any
working directory (``mi.load_file(dvr_mi.scenes.path("demo.xml"))``); the transfer functions
they read are in ``tf/`` beside them."""
import os

FOLDER = os.path.dirname(os.path.abspath(__file__))


def path(name: str) -> str:
    """The file of the shipped scene ``name`` (``"ct_head.xml"``); raises FileNotFoundError
    naming the scenes there for another name."""
    found = os.path.join(FOLDER, name)
    if not os.path.isfile(found):
        have = ", ".join(sorted(f for f in os.listdir(FOLDER) if f.endswith(".xml")))
        raise FileNotFoundError(f"no shipped scene '{name}'; scenes: {have}")
    return found
