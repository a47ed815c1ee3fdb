"""Camera moves about a scene's volume: the command line's views (``--view``, ``--azimuth``,
``--elevation``, ``--zoom``) and the turntable of ``--orbit``.

Every move turns or slides the scene's camera about the volume's centre (the centre of the box
of the shapes that hold a medium, :func:`volume_centre`) and the scene's up axis (the world
axis closest to the scene camera's own up, :func:`up_axis`), so that a view and an orbit mean
the same thing for a shipped scene and for the scene ``dvr-mi render VOLUME`` makes. A
:class:`CameraMove` is a small value: the coordinator hands it to the processes that load the
scene (Dask workers, resident bricks), each of which applies it to its own copy.

Views snap to the world axes. ``front`` is the side the scene's camera looks from, snapped to the
nearest axis perpendicular to up (for a volume file in RAS world axes, as ``dvr-mi render``
frames it: anterior, +y); ``right`` is front x up (RAS: the patient's right, +x), ``top`` the
up axis (RAS: superior, +z, seen with the front at the top of the image); ``back``, ``left`` and
``bottom`` their opposites.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

VIEWS = ("front", "back", "left", "right", "top", "bottom")


def up_axis(up):
    """The world axis closest to a camera's up vector, with its sign (a turntable's axis: the
    camera's own up is tilted whenever it looks up or down).

    >>> up_axis([0.1, -0.3, 0.95])
    [0.0, 0.0, 1.0]
    >>> up_axis([0.2, -0.9, 0.3])
    [0.0, -1.0, 0.0]
    """
    up = np.asarray(up, np.float64)
    i = int(np.argmax(np.abs(up)))
    axis = [0.0, 0.0, 0.0]
    axis[i] = 1.0 if up[i] >= 0 else -1.0
    return axis


def volume_centre(scene):
    """The centre of the bounding box of the scene's shapes that hold a medium (the volume), or
    of the whole scene where none does."""
    import mitsuba as mi
    box = mi.ScalarBoundingBox3f()
    for shape in scene.shapes():
        if shape.interior_medium() is not None:
            box.expand(shape.bbox())
    if not box.valid():
        box = scene.bbox()
    return [0.5 * (float(box.min[i]) + float(box.max[i])) for i in range(3)]


def rotation(axis, degrees):
    """3x3 float64: the right-handed rotation by ``degrees`` about the unit vector ``axis``.

    >>> np.round(rotation([0, 0, 1], 90) @ [1, 0, 0], 12).tolist()
    [0.0, 1.0, 0.0]
    """
    a = np.asarray(axis, np.float64)
    a = a / np.linalg.norm(a)
    t = math.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(t) * k + (1 - math.cos(t)) * (k @ k)


def look_at(origin, target, up):
    """4x4 float64 camera-to-world matrix of Mitsuba's ``lookat`` (columns: left, up, the view
    direction, the origin)."""
    origin, target = np.asarray(origin, np.float64), np.asarray(target, np.float64)
    d = target - origin
    d /= np.linalg.norm(d)
    left = np.cross(np.asarray(up, np.float64), d)
    left /= np.linalg.norm(left)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = left, np.cross(d, left), d, origin
    return m


def _about(m, centre, rot):
    """``m`` (4x4) turned by the 3x3 ``rot`` about the point ``centre``."""
    c = np.asarray(centre, np.float64)
    out = np.array(m, np.float64)
    out[:3, :3] = rot @ out[:3, :3]
    out[:3, 3] = c + rot @ (out[:3, 3] - c)
    return out


def view_frame(m, centre, up, view):
    """The camera-to-world matrix of the axis view ``view`` (:data:`VIEWS`): at the distance of
    the camera ``m`` (4x4) from ``centre``, looking at it, ``up`` the scene's up axis.

    >>> m = look_at([3, 4, 1], [0, 0, 0], [0, 0, 1])
    >>> np.round(view_frame(m, [0, 0, 0], [0, 0, 1], "right")[:3, 3], 9).tolist()   # front: +y
    [5.099019514, 0.0, 0.0]
    """
    if view not in VIEWS:
        raise ValueError(f"view must be one of {', '.join(VIEWS)}, got '{view}'")
    c, u = np.asarray(centre, np.float64), np.asarray(up, np.float64)
    back = np.asarray(m, np.float64)[:3, 3] - c
    dist = float(np.linalg.norm(back)) or 1.0
    side = back - (back @ u) * u                        # the camera's side, perpendicular to up
    if np.linalg.norm(side) < 1e-9 * dist:              # looking along up: the side its up shows
        side = np.asarray(m, np.float64)[:3, 1]
        side = side - (side @ u) * u
    front = np.array(up_axis(side))
    if abs(front @ u) > 0.5:                            # (a side along up itself: any other axis)
        front = np.roll(np.abs(u), 1)
    right = np.cross(front, u)
    where, cam_up = {"front": (front, u), "back": (-front, u), "right": (right, u), "left": (-right, u),
                     "top": (u, front), "bottom": (-u, front)}[view]
    return look_at(c + dist * where, c, cam_up)


@dataclass(frozen=True)
class CameraMove:
    """A move of a scene's camera about the volume's centre and the scene's up axis (module
    docstring), applied in this order: ``view`` (an axis view, None: the scene's camera),
    ``elevation`` (degrees up over the horizontal), ``azimuth`` (degrees about up,
    counter-clockwise seen from above), ``zoom`` (the distance to the centre divided by it: a
    dolly). Worked numbers: a camera at (0, 10, 0) looking at the origin, up +z, moved by
    ``CameraMove(azimuth=90, zoom=2)`` is at (-5, 0, 0)."""
    view: str | None = None
    azimuth: float = 0.0
    elevation: float = 0.0
    zoom: float = 1.0

    def __post_init__(self):
        if self.view is not None and self.view not in VIEWS:
            raise ValueError(f"view must be one of {', '.join(VIEWS)}, got '{self.view}'")
        for name in ("azimuth", "elevation", "zoom"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"{name} must be a finite number, got {getattr(self, name)}")
        if not self.zoom > 0:
            raise ValueError(f"zoom must be > 0, got {self.zoom}")

    @property
    def identity(self) -> bool:
        return self.view is None and self.azimuth == 0 and self.elevation == 0 and self.zoom == 1

    def matrix(self, m, centre, up, turn=0.0):
        """4x4 float64: the camera ``m`` (4x4) moved, then turned by ``turn`` radians about
        ``up`` through ``centre`` (an orbit's frame).

        >>> m = look_at([0, 10, 0], [0, 0, 0], [0, 0, 1])
        >>> np.round(CameraMove(azimuth=90, zoom=2).matrix(m, [0, 0, 0], [0, 0, 1])[:3, 3], 9).tolist()
        [-5.0, 0.0, 0.0]
        """
        c, u = np.asarray(centre, np.float64), np.asarray(up, np.float64)
        m = np.array(m, np.float64)
        if self.view is not None:
            m = view_frame(m, c, u, self.view)
        if self.elevation:
            back = m[:3, 3] - c
            axis = np.cross(back, u)
            if np.linalg.norm(axis) < 1e-9 * max(np.linalg.norm(back), 1e-30):
                axis = -m[:3, 0]                        # looking along up: about the camera's left
            m = _about(m, c, rotation(axis, self.elevation))
        if self.azimuth:
            m = _about(m, c, rotation(u, self.azimuth))
        if self.zoom != 1:
            m[:3, 3] = c + (m[:3, 3] - c) / self.zoom
        if turn:
            m = _about(m, c, rotation(u, math.degrees(turn)))
        return m

    def apply(self, scene, turn=0.0):
        """Move the scene's first sensor (through ``mi.traverse``), then turn it by ``turn``
        radians (an orbit's frame); the up axis is the one of the camera before the move."""
        import mitsuba as mi
        if self.identity and not turn:
            return
        params = mi.traverse(scene.sensors()[0])
        key = next((k for k in params.keys() if k.endswith("to_world")), None)
        if key is None:
            raise ValueError("the scene's sensor has no to_world to move")
        current = params[key]
        m = np.array(current.matrix, np.float64).reshape(4, 4)
        moved = self.matrix(m, volume_centre(scene), up_axis(m[:3, 1]), turn)
        params[key] = type(current)(mi.ScalarTransform4f(moved.tolist()).matrix)
        params.update()


def orbit_camera(scene, angle):
    """Turn the scene's camera by ``angle`` radians about the scene's up axis through the
    volume's centre: a turntable, with no roll between frames."""
    CameraMove().apply(scene, angle)


def orbit_angles(frames):
    """Turntable angles: ``frames`` steps of 2 pi / frames, the first the scene's own camera."""
    return [2.0 * math.pi * i / frames for i in range(frames)]


def pinhole(fov, width, height, spp=1, to_world=None):
    """The properties of the viewer's camera (``mi.load_dict``): a ``perspective`` sensor of
    horizontal field of view ``fov`` degrees on a ``width`` x ``height`` RGB film with the box
    filter, ``spp`` samples a pixel, at ``to_world`` (4x4, None: the identity). The viewer's own
    frames and a brick's frames of another size than the scene's film use it, so that both
    trace the same rays."""
    import mitsuba as mi
    props = {"type": "perspective", "fov": float(fov),
             "film": {"type": "hdrfilm", "width": int(width), "height": int(height), "pixel_format": "rgb",
                      "rfilter": {"type": "box"}},
             "sampler": {"type": "independent", "sample_count": int(spp)}}
    if to_world is not None:
        props["to_world"] = mi.ScalarTransform4f(np.asarray(to_world, np.float64).reshape(4, 4).tolist())
    return props


def pixel_rectangle(to_world, x_fov, size, corners, margin=1):
    """The pixels a pinhole camera's rays can meet a convex body through: (row, column, height,
    width) of the smallest pixel rectangle of a ``size`` (width, height) frame holding the
    projection of the body's ``corners`` (n x 3, world), grown by ``margin`` pixels (float32
    rays round), clipped to the frame; None where a corner is not in front of the camera
    (the body's projection is then unbounded: the whole frame). ``to_world``: the camera's 4x4
    camera-to-world matrix (Mitsuba's: x left, y up, looking along +z), ``x_fov``: its
    horizontal field of view in degrees. A pixel's ray leaves from a point of its square, so
    the rectangle holds every pixel whose square the projection touches.

    Worked numbers: a camera at the origin looking along +z with a 90 degree field of view on a
    10 x 10 frame sees the point (-1, 0, 2) at column 7.5 (x is the camera's left) and row 5;
    the square x, y in [0.5, 1], z = 2 spans columns and rows 2.5 to 3.75: with no margin, rows
    and columns 2 and 3, (2, 2, 2, 2).

    >>> m = np.eye(4)
    >>> sq = [[x, y, 2.0] for x in (0.5, 1.0) for y in (0.5, 1.0)]
    >>> pixel_rectangle(m, 90.0, (10, 10), sq, margin=0)
    (2, 2, 2, 2)
    >>> pixel_rectangle(m, 90.0, (10, 10), [[0.0, 0.0, -1.0]]) is None
    True
    """
    m = np.asarray(to_world, np.float64).reshape(4, 4)
    p = (np.asarray(corners, np.float64) - m[:3, 3]) @ m[:3, :3]        # camera space (orthonormal axes)
    p = p / np.linalg.norm(m[:3, :3], axis=0)
    if np.any(p[:, 2] <= 1e-9 * max(1.0, float(np.abs(p).max()))):
        return None
    width, height = int(size[0]), int(size[1])
    scale = 1.0 / math.tan(math.radians(x_fov) / 2)
    u = (0.5 - 0.5 * scale * p[:, 0] / p[:, 2]) * width
    v = (0.5 - 0.5 * scale * (width / height) * p[:, 1] / p[:, 2]) * height
    c0, c1 = max(0, math.floor(u.min()) - margin), min(width, math.ceil(u.max()) + margin)
    r0, r1 = max(0, math.floor(v.min()) - margin), min(height, math.ceil(v.max()) + margin)
    return r0, c0, max(0, r1 - r0), max(0, c1 - c0)
