"""The peer: the same volume, transfer function, camera and lights in VTK's
``vtkFixedPointVolumeRayCastMapper`` (CPU ray casting), offscreen.

Optional (``pip install -e '.[bench]'``; Debian ``libegl1 libegl-mesa0 libgl1-mesa-dri`` for
EGL on Mesa llvmpipe). Conventions converted here, once:

* VTK's values sit on grid points, Mitsuba's at cell centres: the VTK origin is the centre of
  the first cell, so both interpolate the same samples at the same world points.
* VTK's opacity is per unit distance: a = 1 - exp(-sigma x unit), with
  ``ScalarOpacityUnitDistance`` = unit (default: the sample distance). VTK interpolates opacity
  between its points where dvr interpolates extinction, so the extinction is sampled densely.
* Colours go in as linear RGB and the framebuffer is read back as linear values; the caller
  encodes both images to sRGB the same way.
"""
from __future__ import annotations

import os
import time

import numpy as np

os.environ.setdefault("VTK_DEFAULT_OPENGL_WINDOW", "vtkEGLRenderWindow")


def available():
    try:
        import vtkmodules.vtkRenderingVolume  # noqa: F401
        return True
    except ImportError:
        return False


class VTKPeer:
    """VTK's mapper set up once for the scene (the arguments of :func:`render`), then rendered
    frame by frame: :meth:`frame` (its seconds), :meth:`image`; a benchmark interleaves its
    frames with dvr's, so that the machine's slow phases hit both."""

    def __init__(self, volume, tf, *, origin, target, up, fov_deg, res, sample_distance, background,
                 shading=None, light_direction=None, light_intensity=1.0, unit=None, blend="composite"):
        import vtkmodules.vtkRenderingOpenGL2  # noqa: F401  (registers the OpenGL backend)
        import vtkmodules.vtkRenderingVolumeOpenGL2  # noqa: F401
        from vtkmodules.util.numpy_support import numpy_to_vtk, vtk_to_numpy
        from vtkmodules.vtkCommonDataModel import vtkImageData, vtkPiecewiseFunction
        from vtkmodules.vtkRenderingCore import (vtkColorTransferFunction, vtkLight, vtkRenderer,
                                                 vtkRenderWindow, vtkVolume, vtkVolumeProperty)
        from vtkmodules.vtkRenderingVolume import vtkFixedPointVolumeRayCastMapper

        nx, ny, nz = volume.resolution
        voxel = volume.voxel_size
        img = vtkImageData()
        img.SetDimensions(nx, ny, nz)
        img.SetSpacing(*voxel)
        img.SetOrigin(*[lo + 0.5 * v for lo, v in zip(volume.bbox_min, voxel)])
        arr = numpy_to_vtk(np.ascontiguousarray(volume.array, np.float32).ravel(), deep=True)
        img.GetPointData().SetScalars(arr)

        colour = vtkColorTransferFunction()
        for x, (r, g, b) in zip(tf.color_x, tf.color_rgb):
            colour.AddRGBPoint(float(x), float(r), float(g), float(b))
        # VTK interpolates opacity between its points, dvr extinction: sample the extinction densely
        # (and take the sample distance as VTK's unit distance, so that no opacity saturates at 1).
        unit = sample_distance if unit is None else unit
        opacity = vtkPiecewiseFunction()
        x0, x1 = tf.x_range
        xs = np.unique(np.concatenate([np.linspace(x0, x1, 2048), tf.sigma_x]))
        for x, s in zip(xs, tf.evaluate(xs)[1]):
            opacity.AddPoint(float(x), 1.0 if blend in ("maximum", "minimum") else float(-np.expm1(-s * unit)))
        prop = vtkVolumeProperty()
        prop.SetColor(colour)
        prop.SetScalarOpacity(opacity)
        prop.SetScalarOpacityUnitDistance(unit)
        prop.SetInterpolationTypeToLinear()
        if shading:
            prop.ShadeOn()
            prop.SetAmbient(shading["ambient"])
            prop.SetDiffuse(shading["diffuse"])
            prop.SetSpecular(shading["specular"])
            prop.SetSpecularPower(shading["power"])
        else:
            prop.ShadeOff()

        mapper = vtkFixedPointVolumeRayCastMapper()
        mapper.SetInputData(img)
        mapper.SetAutoAdjustSampleDistances(False)
        mapper.SetSampleDistance(sample_distance)
        mapper.SetImageSampleDistance(1.0)
        {"composite": mapper.SetBlendModeToComposite, "maximum": mapper.SetBlendModeToMaximumIntensity,
         "minimum": mapper.SetBlendModeToMinimumIntensity, "additive": mapper.SetBlendModeToAdditive}[blend]()
        vol = vtkVolume()
        vol.SetMapper(mapper)
        vol.SetProperty(prop)

        ren = vtkRenderer()
        ren.AddVolume(vol)
        ren.SetBackground(*(background if np.ndim(background) else [background] * 3))
        cam = ren.GetActiveCamera()
        cam.SetPosition(*origin)
        cam.SetFocalPoint(*target)
        cam.SetViewUp(*up)
        cam.SetViewAngle(fov_deg)
        ren.ResetCameraClippingRange()
        if light_direction is not None:
            ren.AutomaticLightCreationOff()
            light = vtkLight()
            light.SetLightTypeToSceneLight()
            light.SetPositional(False)
            d = np.asarray(light_direction, float)
            light.SetPosition(*(-d * 1e4))
            light.SetFocalPoint(0, 0, 0)
            light.SetIntensity(light_intensity)
            ren.AddLight(light)
        win = vtkRenderWindow()
        win.SetOffScreenRendering(1)
        win.SetSize(res, res)
        win.AddRenderer(ren)
        win.Render()                            # first frame: setup, not timed
        self.win, self.mapper, self.vtk_to_numpy = win, mapper, vtk_to_numpy

    def frame(self):
        """One frame rendered again from scratch: its seconds."""
        self.mapper.Modified()
        t = time.perf_counter()
        self.win.Render()
        return time.perf_counter() - t

    def image(self):
        """The last frame, linear RGB (H, W, 3) float in [0, 1]."""
        from vtkmodules.vtkRenderingCore import vtkWindowToImageFilter
        grab = vtkWindowToImageFilter()
        grab.SetInput(self.win)
        grab.SetInputBufferTypeToRGB()
        grab.ReadFrontBufferOff()
        grab.Update()
        out = grab.GetOutput()
        w, h, _ = out.GetDimensions()
        pix = self.vtk_to_numpy(out.GetPointData().GetScalars()).reshape(h, w, -1)[::-1, :, :3]
        return pix.astype(np.float64) / 255.0

    def close(self):
        self.win.Finalize()


def render(volume, tf, *, repeats=3, **scene):
    """Render with VTK. ``volume``: dvr_mi.volumes.files.VolumeData; ``tf``: TransferFunction;
    ``scene``: origin, target, up, fov_deg, res, sample_distance, background, and optionally
    ``shading`` (None or dict(ambient, diffuse, specular, power)), light_direction,
    light_intensity, unit and ``blend`` (the mapper's blend mode, ``composite``, ``maximum``,
    ``minimum`` (opacity 1: the pixel is the colour of the value, as ``dvr``'s) or
    ``additive``). Returns (linear RGB image (H, W, 3) float, median seconds per frame after a
    first untimed frame)."""
    peer = VTKPeer(volume, tf, **scene)
    try:
        times = [peer.frame() for _ in range(repeats)]
        return peer.image(), float(np.median(times))
    finally:
        peer.close()
