"""The ``tfmedium`` plugin: a scalar field classified by a transfer function, as a Mitsuba medium.

Defined against the current Mitsuba variant when imported; :mod:`dvr_mi.render.plugins` re-imports it
for each variant.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import drjit as dr
import mitsuba as mi

from ..core.constants import LUMINANCE, KernelConstants, owned_floats, owned_tensor
from ..space.geometry import ray_box
from ..classification.knots import KnotFunction
from ..space.grids import box_to_unit64, texels, trilinear, voxel_size, world_to_unit, world_to_unit64
from ..core.params import ParameterError, PropReader
from ..space.cuts import CutError, cuts_from
from ..classification.transfer_function import (TransferFunctionError, compile_transfer_function, from_control_points,
                                load_transfer_function)
from ..volumes.files import Pick, load_volume, region_reader
from .handoff import ReadVolume
from ..volumes.volume import PLACEMENTS, VolumeData, VolumeFileError, boxed, placement
from .bricks import parse_spec, read_region, world_box

#: Transfer functions of at most this many (merged) control points are classified in arithmetic
#: rather than through the table: below 16 knots arithmetic beats the table, and 12 keeps a margin
#: (``dvr_mi.validation.bench.lookups``; docs/speed.md, lookups per sample).
MAX_ARITHMETIC_KNOTS = 12



def resolve_path(path: str) -> str:
    """A file name as Mitsuba resolves it (relative to the scene file being loaded)."""
    return str(mi.file_resolver().resolve(path))


def gridvolume_from(data: VolumeData, to_world=None):
    """A trilinear ``gridvolume`` holding ``data`` over its box (then ``to_world``), the
    transform from its unit cube to world space, and that transform's inverse in float64 (a 4x4
    array: the placement the ``split`` rule computes with; a brick's and its whole volume's agree
    to float64 round-off)."""
    lo, hi = np.array(data.bbox_min, np.float64), np.array(data.bbox_max, np.float64)
    box = mi.ScalarTransform4f().translate(lo.tolist()).scale((hi - lo).tolist())
    unit_to_world = box if to_world is None else to_world @ box
    world_to_unit64 = box_to_unit64(lo, hi, to_world)
    # a tensor whose first axis has 3 entries is also tried as a 3-vector by Mitsuba's dict
    # reader (nanobind prints a failed conversion per load): hand such a volume over as a grid
    values = data.array[..., None]
    voxels = {"grid": mi.VolumeGrid(np.ascontiguousarray(values, np.float32))} if values.shape[0] == 3 else \
        {"data": owned_tensor(values)}
    return mi.load_dict({
        "type": "gridvolume",
        **voxels,
        "filter_type": "trilinear",
        "wrap_mode": "clamp",
        "to_world": unit_to_world,
    }), unit_to_world, world_to_unit64


def sanitize_volume(volume):
    """Policy for non-finite data: NaN and -inf voxels become the smallest finite value, +inf the
    largest (so a NaN can never reach an image), with a warning naming how many voxels. Returns
    that number. A volume without any finite value is refused."""
    params = mi.traverse(volume)
    tensor = params["data"]
    if bool(dr.all(dr.isfinite(tensor.array), axis=None)[0]):
        return 0                       # checked on the device: no host copy of a large volume
    a = np.array(tensor.array, np.float32)
    bad = ~np.isfinite(a)
    count = int(bad.sum())
    if count == 0:
        return 0
    finite = a[~bad]
    if finite.size == 0:
        raise ValueError(f"tfmedium: parameter 'data': all {a.size} voxels are NaN or infinite")
    lo, hi = float(finite.min()), float(finite.max())
    a = np.where(np.isnan(a) | (a == -np.inf), lo, np.where(a == np.inf, hi, a))
    params["data"] = owned_tensor(a.reshape(tensor.shape))
    params.update()
    message = (f"tfmedium: {count} of {a.size} voxels are NaN or infinite; replaced NaN and -inf by "
               f"the smallest finite value ({lo:g}) and +inf by the largest ({hi:g})")
    warnings.warn(message, RuntimeWarning, stacklevel=3)
    mi.Log(mi.LogLevel.Warn, message)
    return count


class TFMedium(mi.Medium):
    r"""
    .. _medium-tfmedium:

    Transfer-function medium (:monosp:`tfmedium`)
    ---------------------------------------------

    .. pluginparameters::

     * - data
       - |volume|
       - Scalar field (one channel), e.g. a ``gridvolume``. Either this or ``filename``.
     * - filename
       - |string|
       - Volume file loaded in Python with its physical spacing: ``.vol``, ``.npy``, ``.nii``,
         ``.nii.gz``, InVesalius ``.inv3``, a Zarr array (``.zarr``; an OME-Zarr multiscale
         image: ``image.zarr`` its full resolution, ``image.zarr/N`` level N), or
         ``marschner-lobb:N`` (generated), a DICOM series (a folder, or one file), NRRD
         (``.nrrd``, ``.nhdr``), MetaImage (``.mha``, ``.mhd``) or VTK image data (``.vti``).
         Extent = resolution x spacing, in the file's length unit (mm for medical files).
     * - series
       - |string|
       - A DICOM folder holding several series: the ``SeriesInstanceUID`` of the one to read
         (an error lists them). (Default: the folder's only series)
     * - frame
       - |int|
       - A 4-D ``filename`` (a time series: NIfTI, MetaImage): the frame to read, from 0 (an
         error names the range). (Default: the file's only frame)
     * - component
       - |string|
       - A ``filename`` with several values per voxel (NIfTI vectors, MetaImage, ``.vti``): the
         component to read, ``"0"``, ``"1"``, ..., or ``"magnitude"`` (their Euclidean norm).
         (Default: the file's only component)
     * - placement
       - |string|
       - Where a ``filename`` volume lies: ``file`` (where its spacing, origin and direction
         put it, in RAS world axes: :mod:`dvr_mi.volumes.files`) or ``centred`` (the same
         orientation, centred on the origin). Files without a position are centred either way.
         (Default: ``file``)
     * - to_world
       - |transform|
       - Placement of a ``filename`` volume, applied after ``placement``. (Default: none)
     * - volume
       - |object|
       - The ``filename`` volume already read, handed over by ``dvr-mi render VOLUME`` and
         ``dvr-mi view VOLUME`` (:func:`dvr_mi.media.handoff.load_scene`) so that the file is not
         read twice; not written in scene files. (Default: none, the file is read)
     * - transfer_function
       - |string|
       - Path of a JSON file (ours or a ParaView preset), or inline control points
         ``"x r g b a; ..."``: x in data units, r g b linear colour in [0, 1], a the extinction
         per world unit. (Required)
     * - opacity_unit_distance
       - |float|
       - ParaView presets only: the distance their opacity refers to. (Default: 1)
     * - scale
       - |float|
       - Multiplies the extinction. (Default: 1)
     * - brick
       - |string|
       - ``"x0 y0 z0 x1 y1 z1"``: read only these voxels of the ``filename`` volume (and the
         ghost voxels around them, :mod:`dvr_mi.media.bricks`) and let ``dvr`` sample only inside them,
         on the whole volume's sample grid (sort-last rendering, :mod:`dvr_mi.bricked`).
         (Default: the whole volume)
     * - clip_planes
       - |string|
       - The medium's own cut, as ``dvr``'s ``clip_planes``: ``"px py pz nx ny nz; ..."`` in
         world space, the normal towards the side kept. The medium is empty on the other side:
         ``volpath`` renders the same cut volume as ``dvr``, which cuts its segments there
         exactly. (Default: none)
     * - crop
       - |string|
       - The medium's own crop box, as ``dvr``'s ``crop``: ``"x0 y0 z0 x1 y1 z1"``, fractions of
         the volume along its axes; empty outside it. (Default: none)
     * - lut_size
       - |int|
       - Least number of entries of the transfer-function lookup table; more when that puts every
         control point on an entry (control points on a common grid), which makes the table
         exact. (Default: 4096)
     * - (nested phase)
       - |phase|
       - Phase function for ``volpath`` and ``dvr``'s ``single_scatter``. (Default: isotropic)

    Post-classification: the field is interpolated trilinearly, then looked up in the transfer
    function (piecewise linear, through a lookup table). Outside the volume's bounding box the
    medium is empty. NaN and -inf voxels are replaced by the smallest finite value, +inf by the
    largest, with a warning that names how many. Under ``volpath``/``prbvolpath`` the albedo is the transfer-function colour and
    the majorant the transfer function's largest extinction times ``scale``.
    """

    def __init__(self, props):
        mi.Medium.__init__(self, props)
        r = PropReader(props, "tfmedium", ignore=("sample_emitters",))
        data = r.object("data", mi.Volume, "a nested volume (e.g. gridvolume)")
        filename = r.string("filename", None)
        to_world = _transform(r, "to_world")
        mode = r.enum("placement", "file", PLACEMENTS + ("centered",))
        series = r.string("series", None)
        frame = r.int("frame", None, minimum=0)
        component = r.string("component", None)
        brick = r.string("brick", None)
        handed = r.object("volume", ReadVolume, "a volume already read (dvr_mi.media.handoff.load_scene)")
        spec = r.string("transfer_function", None)
        unit = r.float("opacity_unit_distance", 1.0, minimum=0.0, exclusive_minimum=True)
        self.scale_value = r.float("scale", 1.0, minimum=0.0)
        self.lut_size = r.int("lut_size", 4096, minimum=2, maximum=1 << 20)
        self.cuts = _cuts(r)
        r.finish()

        if (data is None) == (filename is None):
            raise r.error("data", "or 'filename' must be given, exactly one of them "
                                  "(a nested volume, or a volume file path)")
        if spec is None:
            raise r.error("transfer_function", "is required: a .json path or 'x r g b a; ...'")
        unit_to_world, self._owned, global_box, self._voxel, placement64, whole = None, None, None, None, None, None
        if brick is not None and filename is None:
            raise r.error("brick", "applies to 'filename' volumes only (the brick is read from the file)")
        if filename is None and (frame is not None or component is not None):
            raise r.error("frame" if frame is not None else "component", "applies to 'filename' volumes only")
        if handed is not None and (filename is None or brick is not None):
            raise r.error("volume", "is handed to a whole 'filename' volume only (the file it was read from)")
        if filename is not None:
            data, unit_to_world, placement64, global_box, self._owned, self._voxel, whole = _file_volume(
                r, FileVolume(filename, to_world, mode, series, frame, component, brick, handed))
        elif to_world is not None or mode != "file":
            raise r.error("to_world" if to_world is not None else "placement",
                          "applies to 'filename' volumes only; give a nested volume its own to_world")
        if data.channel_count() != 1:
            raise r.error("data", f"must have 1 channel (a scalar field), got {data.channel_count()}")
        try:
            tf = load_transfer_function(spec, opacity_unit_distance=unit, resolve=resolve_path)
        except TransferFunctionError as e:
            raise TransferFunctionError(f"tfmedium: parameter 'transfer_function': {e}") from None

        self.volume = data
        self.sanitized_voxels = sanitize_volume(data)
        bb = data.bbox() if global_box is None else global_box
        self._bbox = mi.ScalarBoundingBox3f(bb.min, bb.max)
        # nested volumes: placed as Mitsuba places them, rotated ones too (dvr_mi.space.grids)
        self._unit_to_world = unit_to_world or world_to_unit(data).inverse()
        # the whole volume's unit cube (a brick's grid is a part of it): where ``crop`` is given
        self._volume_to_world = whole or self._unit_to_world
        # a file's rotated or sheared grid fills a box its bounding box is larger than: its medium
        # is that box (the grid's unit cube), not the bounding box, where the clamped grid would
        # repeat its faces. A nested volume keeps Mitsuba's semantics (its bounding box, as
        # `heterogeneous` has it); bricks are axis-aligned.
        lin = np.array(self._unit_to_world.matrix, np.float64)[:3, :3]
        self._oriented = filename is not None and global_box is None and not axis_aligned(lin)
        self._world_to_unit64 = world_to_unit64(data) if placement64 is None else placement64
        self.m_is_homogeneous = False
        self.m_has_spectral_extinction = False
        self.m_sample_emitters = True
        # differentiable parameters: the scale, and the transfer function's control-point values
        self.scale_param = owned_floats([self.scale_value])
        self.table_range = None            # the pre-integration table's (set_table_range)
        self._use_transfer_function(tf)

    # -- transfer-function table ----------------------------------------------------------------
    def _use_transfer_function(self, tf):
        """Take ``tf``, compiled (:func:`dvr_mi.classification.transfer_function.compile_transfer_function`):
        its control points (x fixed) and values (the differentiable parameter
        ``transfer_function.values``), then the lookup table."""
        self.compiled = compile_transfer_function(tf, self.lut_size)
        self.tf_values = owned_tensor(self.compiled.values.astype(np.float32))
        self._build_lut()

    @property
    def tf(self):
        """The transfer function (float64, :class:`dvr_mi.classification.transfer_function.TransferFunction`)."""
        return self.compiled.tf

    @property
    def tf_x(self):
        """The control points' data values (fixed; ``transfer_function.values`` holds theirs)."""
        return self.compiled.x

    def _build_lut(self):
        """The lookup table from the control-point values, by Dr.Jit gathers (so differentiable
        in the values: a table entry is a fixed blend of two control points,
        :class:`dvr_mi.classification.transfer_function.CompiledTransferFunction`)."""
        tfc = self.compiled
        N = tfc.texels
        values = self.tf_values.array
        lo, hi = mi.UInt32(owned_floats(4 * tfc.lower)), mi.UInt32(owned_floats(4 * tfc.upper))
        wf = owned_floats(tfc.weight)
        rgba = [dr.lerp(dr.gather(mi.Float, values, lo + c), dr.gather(mi.Float, values, hi + c), wf)
                for c in range(4)]
        if mi.is_spectral:
            # sRGB-model coefficients per entry (scalar and not differentiable: the colour's
            # gradient is not available in spectral variants; the extinction's is)
            rgb = np.stack([np.array(v, np.float64) for v in rgba[:3]], -1)
            coeff = np.array([list(mi.srgb_model_fetch(mi.ScalarColor3f(*c))) for c in rgb], np.float32)
            rgba[:3] = [mi.Float(coeff[:, c]) for c in range(3)]
        elif mi.is_monochromatic:
            rgba[:3] = [sum(float(LUMINANCE[c]) * rgba[c] for c in range(3)),
                        dr.zeros(mi.Float, N), dr.zeros(mi.Float, N)]
        table = dr.zeros(mi.Float, 4 * N)
        for c in range(4):
            dr.scatter(table, rgba[c], dr.arange(mi.UInt32, N) * 4 + c)
        dr.eval(table)                 # its own buffer: the render kernel only reads it
        self.lut = mi.Texture1f(mi.TensorXf(table, shape=(N, 4)), use_accel=False,
                                filter_mode=dr.FilterMode.Linear, wrap_mode=dr.WrapMode.Clamp)
        self.lut_table = table
        # few control points: classified in arithmetic, exactly (no table read; bench_lookups)
        few = len(tfc.x) <= MAX_ARITHMETIC_KNOTS and not mi.is_spectral
        self.knots = KnotFunction(tfc.x, values, 4) if few else None
        self._lut_sigma = None          # read back from the table when needed (lut_sigma)
        # read from memory in the kernel (the texture coordinate's coefficients, the majorant,
        # the support): a new transfer function reuses the compiled kernel
        c = KernelConstants([*tfc.texture_coordinate(), tfc.max_sigma * self.scale_value, *tfc.support])
        self._lut_a, self._lut_b, self._majorant, self._support_lo, self._support_hi = (c[i] for i in range(5))

    @property
    def lut_sigma(self):
        """The table's extinction entries (float64, for pre-integrated depths), read back from
        the device once per table."""
        if self._lut_sigma is None:
            self._lut_sigma = np.array(self.lut_table, np.float64)[3::4][:self.compiled.entries]
        return self._lut_sigma

    def set_table_range(self, span):
        """The data range (lo, hi) the pre-integration table spans (None: this medium's data's
        own range): the bricks of one volume take the whole volume's, so that every brick's
        table is the single render's."""
        self.table_range = None if span is None else (float(span[0]), float(span[1]))

    def data_range(self):
        """(lowest, highest) value of this medium's data (a brick's: its voxels and ghost voxels),
        reduced on the device."""
        a = self.data_tensor().array
        return float(dr.min(a, axis=None)[0]), float(dr.max(a, axis=None)[0])

    def set_transfer_function(self, tf):
        """Replace the transfer function (a TransferFunction, a .json path or inline text) and
        rebuild the lookup table; the table's coefficients are opaque and its texture keeps its
        power-of-two size, so the next render reuses the compiled kernel when the size agrees."""
        if isinstance(tf, str):
            try:
                tf = load_transfer_function(tf, resolve=resolve_path)
            except TransferFunctionError as e:
                raise TransferFunctionError(f"tfmedium: transfer function: {e}") from None
        self._use_transfer_function(tf)

    # -- what the dvr integrator calls --------------------------------------------------------
    def contains(self, p):
        """Lanes whose world point p lies in the volume's bounding box, widened by 1e-3 voxel:
        a sample on a face (the entry point of a segment, rounded to float32 just outside)
        belongs to the volume. A file's rotated grid: its own box, in its unit cube."""
        if self._oriented:
            u = mi.Transform4f(self.world_to_unit()) @ mi.Point3f(p)
            pad = mi.ScalarVector3f([1e-3 / n for n in self.volume.resolution()])
            return dr.all((u >= -pad) & (u <= 1 + pad))
        pad = 1e-3 * self.min_voxel_size()
        lo, hi = self._bbox.min - pad, self._bbox.max + pad
        return dr.all((p >= lo) & (p <= hi))

    def voxel_size(self):
        """World size of a voxel along x, y, z (the length of the voxel's edge vectors); for a
        file's volume from its header in float64 (a brick and the whole volume agree exactly)."""
        if self._voxel is not None:
            return list(self._voxel)
        return voxel_size(self.world_to_unit(), self.volume.resolution())

    def owned_box(self):
        """The world box of the voxels a ``brick`` owns (None: the whole volume)."""
        return self._owned

    def min_voxel_size(self) -> float:
        return min(self.voxel_size())

    def data_tensor(self):
        """The scalar field's values, (Z, Y, X, 1)."""
        return mi.traverse(self.volume)["data"]

    def world_to_unit(self):
        return self._unit_to_world.inverse()

    def volume_to_unit(self):
        """World to the whole volume's unit cube (a brick's :meth:`world_to_unit` is its own
        grid's): the frame of ``crop``."""
        return self._volume_to_world.inverse()

    def world_to_unit64(self):
        """:meth:`world_to_unit` in float64 (a 4x4 array): a file's placement composed and
        inverted in float64 (:func:`gridvolume_from`), a nested volume's from its bounding box
        (:func:`dvr_mi.space.grids.world_to_unit64`)."""
        return self._world_to_unit64

    def eval_data(self, p, active=True, expand=False):
        """The interpolated scalar field at world points p. ``expand``: by explicit gathers whose
        reverse-mode scatters accumulate per thread (``dr.ReduceMode.Expand``), not by the
        volume's atomics (the same values up to rounding)."""
        if expand:
            tensor = self.data_tensor()
            res = KernelConstants(tensor.shape[2::-1], mi.UInt32)
            return trilinear(tensor.array, [res[i] for i in range(3)], self.world_to_unit(), p, mi.Float, active,
                             mode=dr.ReduceMode.Expand)
        it = dr.zeros(mi.Interaction3f, dr.width(p))
        it.p = p
        return self.volume.eval_1(it, active)

    def eval_optics(self, p, wavelengths, active=True, expand=False):
        """(sigma_t, colour) at world points p, as ``mi.Spectrum``; zero outside the bbox."""
        active = mi.Bool(active) & self.contains(p)
        return self.classify(self.eval_data(p, active, expand), wavelengths, active, expand)

    def may_extinguish(self, s):
        """Lanes whose data value s can have a non-zero extinction (False: exactly 0)."""
        return (s > self._support_lo) & (s < self._support_hi)

    def lookup(self, u, active, expand=False):
        """The table's r, g, b, extinction at texture coordinates u (linear, clamped).
        ``expand``: two explicit gathers whose reverse-mode scatter accumulates into a copy of
        the small table per thread (``dr.ReduceMode.Expand``), not by atomics that every sample
        of the image contends for; the same values as the texture."""
        if not expand:
            return self.lut.eval(mi.Point1f(u), active)
        i0, i1, w = texels(u, dr.width(self.lut_table) // 4)
        a = dr.gather(mi.Array4f, self.lut_table, i0, active, mode=dr.ReduceMode.Expand)
        b = dr.gather(mi.Array4f, self.lut_table, i1, active, mode=dr.ReduceMode.Expand)
        return dr.lerp(a, b, w)

    def classify(self, s, wavelengths, active=True, expand=False):
        """(sigma_t, colour) of data values s: the transfer function in arithmetic where it has
        at most :data:`MAX_ARITHMETIC_KNOTS` control points (:class:`dvr_mi.classification.knots.KnotFunction`:
        exact), else its lookup table (always in reverse mode, ``expand``)."""
        if self.knots is not None and not expand:
            v = self.knots(s)
            if mi.is_monochromatic:
                v[0] = sum(float(LUMINANCE[c]) * v[c] for c in range(3))
        else:
            v = self.lookup(dr.fma(s, self._lut_a, self._lut_b), active, expand)
        sigma = dr.select(active, v[3] * self.scale_param, 0.0)
        if mi.is_spectral:
            colour = mi.Spectrum(mi.srgb_model_eval(mi.Array3f(v[0], v[1], v[2]), wavelengths))
        elif mi.is_monochromatic:
            colour = mi.Spectrum(v[0])
        else:
            colour = mi.Spectrum(mi.Color3f(v[0], v[1], v[2]))
        return mi.Spectrum(sigma), colour

    # -- the mi.Medium interface (volpath, prbvolpath) --------------------------------------
    def get_majorant(self, mei, active=True):
        return mi.Spectrum(self._majorant)

    def bbox(self):
        """The volume's world box (the whole volume's, for a brick): empty outside it."""
        return self._bbox

    def intersect_aabb(self, ray):
        """The ray's interval in the volume's box: its bounding box, or a file's rotated grid's
        own box (the ray in the grid's unit cube, where t is the same)."""
        if self._oriented:
            m = mi.Transform4f(self.world_to_unit())
            return ray_box(m @ mi.Point3f(ray.o), m @ mi.Vector3f(ray.d), (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
        return ray_box(ray.o, ray.d, self._bbox.min, self._bbox.max)

    def get_scattering_coefficients(self, mei, active=True):
        """Zero outside what the medium's own ``clip_planes`` and ``crop`` keep (``dvr`` cuts
        its segments there instead)."""
        if self.cuts:
            active = mi.Bool(active) & self.cuts.contains(mei.p, self.volume_to_unit())
        sigma_t, colour = self.eval_optics(mei.p, mei.wavelengths, active)
        sigma_n = dr.maximum(mi.Spectrum(self._majorant) - sigma_t, 0.0)
        return sigma_t * colour, sigma_n, sigma_t

    def traverse(self, cb):
        cb.put("data", self.volume, mi.ParamFlags.Differentiable)
        cb.put("scale", self.scale_param, mi.ParamFlags.Differentiable)
        cb.put("transfer_function.values", self.tf_values, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys=[]):
        """After ``params.update()``: a new scale, or new control-point values (shape (n, 4),
        colours in [0, 1], extinction >= 0: checked), rebuild the table, differentiably."""
        # Mitsuba passes each key's last component ('values' for 'transfer_function.values')
        names = {k.rsplit(".", 1)[-1] for k in keys}
        changed = lambda name: not keys or name.rsplit(".", 1)[-1] in names
        if changed("scale"):
            scale = float(dr.detach(self.scale_param)[0]) if dr.width(self.scale_param) == 1 else None
            if scale is None or not np.isfinite(scale) or scale < 0:
                raise ValueError(f"tfmedium: parameter 'scale' must be one finite value >= 0, got {self.scale_param}")
            self.scale_value = scale
        if changed("transfer_function.values") or changed("scale"):
            values = np.array(dr.detach(self.tf_values.array), np.float64)
            if values.size != 4 * len(self.tf_x):
                raise TransferFunctionError(
                    f"tfmedium: parameter 'transfer_function.values' must have shape ({len(self.tf_x)}, 4) "
                    f"(r, g, b, extinction at the {len(self.tf_x)} fixed control points), got {self.tf_values.shape}")
            try:
                tf = from_control_points(self.tf_x, values.reshape(-1, 4))
            except TransferFunctionError as e:
                raise TransferFunctionError(f"tfmedium: parameter 'transfer_function.values': {e}") from None
            self.compiled = compile_transfer_function(tf, self.lut_size)
            self._build_lut()

    def to_string(self):
        x0, x1 = self.tf.x_range
        return (f"TFMedium[bbox={self._bbox}, resolution={list(self.volume.resolution())}, "
                f"tf=[{x0:g}, {x1:g}] max sigma {self.tf.max_sigma:g}, scale={self.scale_value:g}]")


def _placed_voxel(voxel, to_world):
    """A file voxel's (x, y, z) edge lengths after ``to_world`` (float64)."""
    if to_world is None:
        return tuple(float(v) for v in voxel)
    lin = np.array(to_world.matrix, np.float64)[:3, :3]
    return tuple(float(np.linalg.norm(lin[:, i]) * voxel[i]) for i in range(3))


def _placed(to_world, header, mode):
    """``to_world`` after the file's placement of its box (:func:`dvr_mi.volumes.volume.placement`)."""
    frame = placement(header, mode)
    if frame is None:
        return to_world
    frame = mi.ScalarTransform4f(frame.tolist())
    return frame if to_world is None else to_world @ frame


def axis_aligned(lin):
    """A 3x3 linear map that takes boxes to boxes: one non-zero entry in each row and column
    (scales, flips, axis permutations).

    >>> axis_aligned(np.array([[0, -2, 0], [1, 0, 0], [0, 0, 3]])), axis_aligned(np.ones((3, 3)))
    (True, False)
    """
    nonzero = np.abs(np.asarray(lin, np.float64)) > 1e-9 * np.abs(lin).max()
    return bool(np.all(nonzero.sum(axis=0) == 1) and np.all(nonzero.sum(axis=1) == 1))


@dataclass(frozen=True)
class FileVolume:
    """What ``tfmedium`` reads a ``filename`` volume by: the file, its placement (``to_world``,
    ``mode``), the DICOM ``series``, the ``frame`` or ``component`` picked, the ``brick`` (None:
    the whole volume) and ``handed``, the volume already read from it (a
    :class:`dvr_mi.media.handoff.ReadVolume`; None: read the file)."""
    filename: str
    to_world: object
    mode: str
    series: str = None
    frame: int = None
    component: str = None
    brick: str = None
    handed: object = None


def _file_volume(r, f: FileVolume):
    """(gridvolume, its unit-to-world transform, world-to-unit float64 array, the whole volume's
    world box or None, the owned world box or None, the voxel size, the whole volume's unit-to-world
    transform or None) of tfmedium's ``filename``
    (its ``brick`` only, where given); errors name the parameter (``r``: the PropReader)."""
    path = f.filename if f.filename.startswith("marschner-lobb:") else resolve_path(f.filename)
    try:
        pick = Pick.of(f.frame, f.component)
    except VolumeFileError as e:
        raise r.error("component", str(e).removeprefix("component ")) from None
    try:
        if f.brick is None:
            vol = load_volume(path, f.series, pick) if f.handed is None else f.handed.volume
            placed = _placed(f.to_world, vol, f.mode)
            data, unit_to_world, placement64 = gridvolume_from(vol, placed)
            return data, unit_to_world, placement64, None, None, _placed_voxel(vol.voxel_size, placed), None
        return brick_volume(path, f.brick, f.to_world, f.mode, f.series, pick)
    except VolumeFileError as e:
        raise VolumeFileError(f"tfmedium: parameter 'filename': {e}") from None
    except ValueError as e:
        raise r.error("brick", str(e).split("parameter 'brick' ", 1)[-1]) from None


def brick_volume(path, spec, to_world, mode="file", series=None, pick=None):
    """(gridvolume of the brick's voxels and ghost, its unit-to-world transform and world-to-unit
    float64 array, the whole volume's world box, the owned world box, the voxel size, the whole
    volume's unit-to-world transform) of the ``brick`` "x0 y0 z0 x1 y1 z1"
    of a volume file: only the brick and its ghost voxels are read (:mod:`dvr_mi.media.bricks`). The
    placement must take boxes to boxes (:func:`axis_aligned`: bricks are boxes in world space)."""
    header, read = region_reader(path, series, pick)
    to_world = _placed(to_world, header, mode)
    if to_world is not None and not axis_aligned(np.array(to_world.matrix, np.float64)[:3, :3]):
        raise ValueError("parameter 'brick' needs an axis-aligned placement (to_world of scales, flips, "
                         "axis permutations and translations only, the file's direction included)")
    res, bmin, bmax = header.resolution, header.bbox_min, header.bbox_max
    lo, hi = parse_spec(spec, res)
    rlo, rhi = read_region(lo, hi, res)
    rhi = tuple(max(h, min(l + 1, n)) for l, h, n in zip(rlo, rhi, res))   # a brick that owns nothing reads one voxel
    wlo, whi = world_box(rlo, rhi, res, bmin, bmax)
    data = boxed(read(rlo, rhi), wlo, whi, path)
    volume, unit_to_world, placement64 = gridvolume_from(data, to_world)

    def placed(a, b):
        box = mi.ScalarBoundingBox3f()
        for corner in range(8):
            q = [b[i] if corner >> i & 1 else a[i] for i in range(3)]
            box.expand(to_world @ mi.ScalarPoint3f(q) if to_world is not None else mi.ScalarPoint3f(q))
        return box
    voxel = [(b - a) / n for a, b, n in zip(bmin, bmax, res)]
    whole = mi.ScalarTransform4f().translate(list(bmin)).scale([b - a for a, b in zip(bmin, bmax)])
    return volume, unit_to_world, placement64, placed(bmin, bmax), placed(*world_box(lo, hi, res, bmin, bmax)), \
        _placed_voxel(voxel, to_world), whole if to_world is None else to_world @ whole


def _cuts(r):
    """The medium's own ``clip_planes`` and ``crop`` (:class:`dvr_mi.space.cuts.Cuts`) from the
    PropReader ``r``; a bad one is a ParameterError naming it."""
    try:
        return cuts_from(r.string("clip_planes", None), r.string("crop", None))
    except CutError as e:
        raise ParameterError(f"tfmedium: {e}") from None


def _transform(reader, name):
    value = reader.transform(name)
    return None if value is None else mi.ScalarTransform4f(value.matrix)


mi.register_medium("tfmedium", lambda props, cls=TFMedium: cls(props))
