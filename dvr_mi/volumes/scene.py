"""A scene around a volume file: what ``dvr-mi render VOLUME --preset NAME`` renders.

:func:`write_scene` writes a Mitsuba scene XML (and, for presets computed from the data, its
transfer function as JSON beside it) that frames the volume in its true place: the ``dvr``
integrator, a perspective camera looking at the volume's centre from the front, right and above
(RAS axes: +y anterior, +z superior) at a distance where its bounding sphere fills the view, a
dim constant environment, a key light for ``shading="phong"``, the ``tfmedium`` and a cube
fitted to the volume's placed box. The XML keeps the shipped scenes' defaults (``spp``, ``res``,
``shading``, ``gradient``) and ``termination``, so ``-D`` sets them as it does there.
"""
from __future__ import annotations

import json
import os
from xml.sax.saxutils import quoteattr

import numpy as np

from ..classification import presets
from ..classification.transfer_function import to_dict
from .volume import VolumeData, placement

#: Direction from the volume's centre to the camera (front, right, above).
VIEW = (0.42, 0.82, 0.38)

#: Vertical field of view of the camera, degrees.
FOV = 30.0


def framing(corners, fov=FOV, view=VIEW, margin=1.05):
    """(eye, target) of a camera looking along ``-view`` at the centre of ``corners`` ((8, 3)
    world points, the up axis +z), as close as it can be with every corner inside the square
    view of ``fov`` degrees (and ``margin`` of room around them).

    >>> eye, target = framing(np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]),
    ...                       view=(0, 1, 0), margin=1)
    >>> round(float(np.linalg.norm(eye - target)), 3)              # 1 + 1 / tan(15 deg)
    4.732
    """
    corners = np.asarray(corners, np.float64)
    target = 0.5 * (corners.min(axis=0) + corners.max(axis=0))
    back = np.asarray(view, np.float64) / np.linalg.norm(view)
    right = np.cross(up_axis(back), back)
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    rel = corners - target
    reach = np.maximum(np.abs(rel @ right), np.abs(rel @ up)) * margin / np.tan(np.radians(fov) / 2)
    return target + back * float(np.max(rel @ back + reach)), target


def up_axis(back):
    """The camera's up: +z, or +y when it looks along z."""
    return (0.0, 1.0, 0.0) if abs(back[2]) > 0.95 * np.linalg.norm(back) else (0.0, 0.0, 1.0)


def view_of(vol: VolumeData):
    """From where the camera looks: :data:`VIEW`, or, at a volume one voxel thick (a 2-D
    image), from the side of its normal that :data:`VIEW` is on, tilted a little towards it."""
    thin = [i for i, n in enumerate(vol.resolution) if n == 1]
    if len(thin) != 1:
        return np.asarray(VIEW)
    normal = vol.direction[:, thin[0]]
    normal = normal * (1.0 if normal @ VIEW >= 0 else -1.0)
    view = normal + 0.3 * np.asarray(VIEW)
    return view / np.linalg.norm(view)


def cube_matrix(vol: VolumeData, mode="file", margin=1e-3):
    """4x4 float64 placing Mitsuba's cube ([-1, 1]^3) on the volume's box (slightly larger, so
    that the box's faces are not the cube's)."""
    lo, hi = np.asarray(vol.bbox_min, np.float64), np.asarray(vol.bbox_max, np.float64)
    box = np.eye(4)
    box[:3, :3] = np.diag(0.5 * (hi - lo) * (1 + margin))
    box[:3, 3] = 0.5 * (lo + hi)
    frame = placement(vol, mode)
    return box if frame is None else frame @ box


def _vec(v):
    return ", ".join(f"{float(x):.9g}" for x in v)


#: The integrator of a volume's scene, its settings ``<default>`` values that ``-D`` sets.
INTEGRATOR = """    <default name="termination" value="0.999"/>
    <default name="quadrature" value="riemann"/>
    <default name="blend" value="composite"/>
    <default name="clip_planes" value=""/>
    <default name="window" value=""/>
    <default name="iso_values" value=""/>
    <integrator type="dvr" id="integrator">
        <string name="shading" value="$shading"/>
        <string name="gradient" value="$gradient"/>
        <float name="termination" value="$termination"/>
        <string name="quadrature" value="$quadrature"/>
        <string name="blend" value="$blend"/>
        <string name="clip_planes" value="$clip_planes"/>
        <string name="window" value="$window"/>
        <string name="iso_values" value="$iso_values"/>
    </integrator>
"""

#: The ``<default>`` values of a volume's scene (:func:`scene_xml`): the film's edge and samples per pixel.
SCENE_DEFAULTS = {"res": 512, "spp": 4}


def scene_xml(volume_path, vol: VolumeData, transfer_function, mode="file", series=None, pick=None, **defaults):
    """The scene XML text (see the module docstring); ``transfer_function`` is a JSON path,
    ``series`` a DICOM series UID, ``pick`` a :class:`dvr_mi.volumes.files.Pick` (a frame or
    component); ``defaults``: its ``<default>`` values (:data:`SCENE_DEFAULTS`, ``res`` and ``spp``)."""
    unknown = sorted(set(defaults) - set(SCENE_DEFAULTS))
    if unknown:
        raise TypeError(f"scene_xml: unknown default {', '.join(map(repr, unknown))}; the defaults are "
                        f"{', '.join(SCENE_DEFAULTS)}")
    res, spp = ({**SCENE_DEFAULTS, **defaults}[k] for k in ("res", "spp"))
    chosen = "" if series is None else f"\n        <string name=\"series\" value={quoteattr(series)}/>"
    if pick is not None and pick.frame is not None:
        chosen += f"\n        <integer name=\"frame\" value=\"{pick.frame}\"/>"
    if pick is not None and pick.component is not None:
        chosen += f"\n        <string name=\"component\" value=\"{pick.component}\"/>"
    view = view_of(vol)
    eye, target = framing(vol.world_corners(mode), view=view)
    cube = " ".join(f"{float(x):.9g}" for x in cube_matrix(vol, mode).reshape(-1))
    return f"""<scene version="3.0.0">
    <!-- {os.path.basename(str(volume_path))}: {'x'.join(map(str, vol.resolution))} voxels of \
{_vec(vol.voxel_size)} ({vol.units or 'units unknown'}), placement '{mode}' (RAS world axes) -->
    <default name="spp" value="{spp}"/>
    <default name="res" value="{res}"/>
    <default name="shading" value="emission"/>
    <default name="gradient" value="precomputed"/>
{INTEGRATOR}    <sensor type="perspective" id="sensor">
        <float name="fov" value="{FOV:g}"/>
        <transform name="to_world">
            <lookat origin="{_vec(eye)}" target="{_vec(target)}" up="{_vec(up_axis(view))}"/>
        </transform>
        <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
        <film type="hdrfilm" id="film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <emitter type="constant" id="environment"><rgb name="radiance" value="0.02, 0.02, 0.02"/></emitter>
    <emitter type="directional" id="light">
        <vector name="direction" value="-0.5, -1, -0.6"/>
        <rgb name="irradiance" value="1.3, 1.25, 1.2"/>
    </emitter>
    <medium type="tfmedium" id="medium">
        <string name="filename" value={quoteattr(os.path.abspath(str(volume_path)))}/>
        <string name="placement" value="{mode}"/>{chosen}
        <string name="transfer_function" value={quoteattr(os.path.abspath(transfer_function))}/>
    </medium>
    <shape type="cube" id="volume">
        <transform name="to_world"><matrix value="{cube}"/></transform>
        <bsdf type="null"/>
        <ref name="interior" id="medium"/>
    </shape>
</scene>
"""


def write_scene(volume_path, vol: VolumeData, preset: str, xml_path: str, mode="file", **options):
    """Write the scene XML for ``vol`` (loaded from ``volume_path``) with the transfer function
    of ``preset`` to ``xml_path``; a preset computed from the data goes beside it as
    ``<name>.tf.json``. Returns ``xml_path``."""
    tf = presets.transfer_function_for(preset, vol)     # checks the name, and that the data has a structure
    if presets.from_data(preset):
        tf_path = os.path.splitext(xml_path)[0] + ".tf.json"
        with open(tf_path, "w", encoding="utf-8") as f:
            json.dump(to_dict(tf, f"preset '{preset}' for {os.path.basename(str(volume_path))}"), f, indent=1)
    else:
        tf_path = presets.path_of(preset)
    with open(xml_path, "w", encoding="utf-8") as f:
        f.write(scene_xml(volume_path, vol, tf_path, mode, **options))
    return xml_path

