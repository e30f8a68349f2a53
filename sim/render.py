"""Off-screen rendering of RGB, depth and instance segmentation.

One :class:`Renderer` owns one OpenGL context and one MuJoCo render context
and serves every camera of a world (each camera renders into a viewport of
its own size inside one off-screen buffer). Creating a context costs tenths of
a second, so keep a renderer alive and :meth:`Renderer.bind` it to the next
world instead of making a new one.

Outputs follow ``DESIGN.md``: RGB ``uint8 (H, W, 3)``, depth ``float32 (H, W)``
metres along the optical axis (background = far plane), segmentation
``int32 (H, W)`` of labels (:data:`sim.scene.LABEL_SKY`, ``LABEL_TERRAIN``,
``LABEL_ROCK``, ``LABEL_ROVER``, ``LABEL_TUBE0 + i``).

``MUJOCO_GL`` must be set before MuJoCo is imported; ``import sim`` sets it
to ``egl`` unless the caller chose another backend.
"""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass

import mujoco
import numpy as np

from sim.camera import CameraModel
from sim.errors import RenderError
from sim.scenario import Scenario
from sim.scene import LABEL_SKY, TUBE_VISUAL_GROUP, World

_INSTALL_EGL = ("install Mesa's EGL (Debian/Ubuntu: `sudo apt-get install libegl1 "
                "libgl1-mesa-dri`; setup.sh does this)")


def _backend() -> str:
    return os.environ.get("MUJOCO_GL", "egl").strip().lower() or "egl"


def how_to_fix(backend: str) -> str:
    """What to do when the off-screen renderer of ``MUJOCO_GL=backend`` cannot start."""
    if backend == "egl":
        return (f"To fix it, {_INSTALL_EGL}; on a machine without EGL, install OSMesa "
                "(`sudo apt-get install libosmesa6`) and set MUJOCO_GL=osmesa.")
    if backend == "osmesa":
        return ("To fix it, install OSMesa (`sudo apt-get install libosmesa6`), or unset "
                f"MUJOCO_GL to use EGL (the default) and {_INSTALL_EGL}.")
    if backend == "glfw":
        return ("GLFW needs a display; to render off-screen, unset MUJOCO_GL (EGL is the "
                f"default) and {_INSTALL_EGL}.")
    return ("To fix it, unset MUJOCO_GL (EGL is the default) or set it to egl, osmesa or "
            f"glfw; EGL needs Mesa: {_INSTALL_EGL}.")


@dataclass(frozen=True)
class Frame:
    """One camera's images with the camera model they were taken with.

    Attributes:
        camera: intrinsics and pose (OpenCV convention).
        rgb: (H, W, 3) uint8, or None if not rendered.
        depth_m: (H, W) float32 metres, or None.
        labels: (H, W) int32 segmentation labels, or None.
    """

    camera: CameraModel
    rgb: np.ndarray | None = None
    depth_m: np.ndarray | None = None
    labels: np.ndarray | None = None


def render_size(scenario: Scenario) -> tuple[int, int]:
    """(width, height) that holds every camera of ``scenario``: the NavCams' and the wrist
    camera's, each the larger (the size of the scene's off-screen buffer too)."""
    nav, wrist = scenario.navcam, scenario.wrist_camera
    return max(nav.width, wrist.width), max(nav.height, wrist.height)


def _make_gl_context(width: int, height: int):
    """An off-screen OpenGL context for the backend ``MUJOCO_GL`` names (default EGL).

    The backend module is imported directly, so this works even when ``mujoco``
    was imported before ``MUJOCO_GL`` was set (it would then pick GLFW).
    """
    backend = _backend()
    modules = {"egl": "mujoco.egl", "osmesa": "mujoco.osmesa", "glfw": "mujoco.glfw"}
    if backend not in modules:
        raise RenderError(f"the off-screen renderer cannot start: MUJOCO_GL={backend!r} is "
                          f"not a backend fetchbench can use. {how_to_fix(backend)}")
    try:
        cls = importlib.import_module(modules[backend]).GLContext
        ctx = cls(width, height)
        ctx.make_current()
    except Exception as exc:  # EGL/OSMesa raise many types
        reason = f"{type(exc).__name__}: {str(exc).rstrip('. ')}"
        raise RenderError(f"the off-screen renderer (MUJOCO_GL={backend}) could not start: "
                          f"{reason}. {how_to_fix(backend)}") from None
    return ctx


class Renderer:
    """Renders the cameras of a :class:`~sim.scene.World`.

    Usage::

        with Renderer(world) as r:
            rgb = r.rgb("navcam_left")
            frame = r.frame("wrist", depth=True, segmentation=True)
    """

    def __init__(self, world: World | None = None, *, max_width: int = 1280,
                 max_height: int = 960) -> None:
        self._gl = _make_gl_context(max_width, max_height)
        self.max_size = (max_width, max_height)
        """The largest (width, height) of a camera this renderer was made for."""
        self._ctx: mujoco.MjrContext | None = None
        self._model: mujoco.MjModel | None = None
        self._world: World | None = None
        self._option = mujoco.MjvOption()
        # Hide sites (the tcp marker) and the collision groups; show 0-2.
        self._option.sitegroup[:] = 0
        self._option.geomgroup[:] = [1, 1, 1, 0, 0, 0]
        self._tubes_only = mujoco.MjvOption()
        self._tubes_only.sitegroup[:] = 0
        self._tubes_only.geomgroup[:] = 0
        self._tubes_only.geomgroup[TUBE_VISUAL_GROUP] = 1
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._scene: mujoco.MjvScene | None = None
        if world is not None:
            self.bind(world)

    @classmethod
    def for_scenario(cls, scenario: Scenario, world: World | None = None) -> Renderer:
        """A renderer sized for the cameras of ``scenario`` (:func:`render_size`)."""
        width, height = render_size(scenario)
        return cls(world, max_width=width, max_height=height)

    def fits(self, scenario: Scenario) -> bool:
        """Whether this renderer was made large enough for ``scenario``'s cameras."""
        width, height = render_size(scenario)
        return width <= self.max_size[0] and height <= self.max_size[1]

    # -- lifetime ------------------------------------------------------------------------
    def bind(self, world: World) -> None:
        """Points the renderer at a world (re-uploads textures only if the model changed)."""
        self._world = world
        if world.model is self._model:
            return
        world.ensure_textures()  # uploaded with the context below
        self._gl.make_current()
        if self._ctx is not None:
            self._ctx.free()
        model = world.model
        try:
            self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        except Exception as exc:  # any failure here means no usable GL
            raise RenderError(f"MuJoCo could not create a render context ({exc}). "
                              f"{how_to_fix(_backend())}") from None
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=max(2000, 2 * model.ngeom + 100))
        self._model = model
        extent = model.stat.extent
        near = np.float32(model.vis.map.znear * extent)
        far = np.float32(model.vis.map.zfar * extent)
        # Reversed-Z depth buffer -> metric depth (as mujoco.Renderer does it).
        c = -(far + near) / (far - near)
        d = -(np.float32(2) * far * near) / (far - near)
        self._depth_c = float(np.float32(-0.5) * c - np.float32(0.5))
        self._depth_d = float(np.float32(-0.5) * d)

    def close(self) -> None:
        """Frees the GL resources; the renderer cannot be used afterwards."""
        if self._gl is None:
            return
        if self._ctx is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
        self._gl.free()
        self._gl = None
        self._model = None

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:  # never raise from a finaliser
            pass

    # -- rendering -----------------------------------------------------------------------
    def _prepare(self, camera: str, option: mujoco.MjvOption) -> tuple[int, int]:
        if self._world is None or self._ctx is None or self._gl is None:
            raise RenderError("the renderer is closed or not bound to a world")
        world = self._world
        if camera not in world.camera_sizes:
            raise RenderError(f"unknown camera {camera!r}; cameras: "
                              f"{', '.join(world.camera_sizes)}")
        width, height = world.camera_sizes[camera]
        self._camera.fixedcamid = world.model.camera(camera).id
        self._gl.make_current()
        mujoco.mjv_updateScene(world.model, world.data, option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self._scene)
        return width, height

    def rgb(self, camera: str) -> np.ndarray:
        """(H, W, 3) uint8 colour image of ``camera`` in the world's current state."""
        w, h = self._prepare(camera, self._option)
        rect = mujoco.MjrRect(0, 0, w, h)
        mujoco.mjr_render(rect, self._scene, self._ctx)
        buf = np.empty((h, w, 3), np.uint8)
        mujoco.mjr_readPixels(buf, None, rect, self._ctx)
        return buf[::-1].copy()  # OpenGL rows run bottom-up

    def depth(self, camera: str) -> np.ndarray:
        """(H, W) float32 depth in metres along the optical axis."""
        w, h = self._prepare(camera, self._option)
        rect = mujoco.MjrRect(0, 0, w, h)
        flags = self._scene.flags
        saved = flags.copy()
        # Segment mode skips shading and gives crisper far depth.
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            mujoco.mjr_render(rect, self._scene, self._ctx)
            buf = np.empty((h, w), np.float32)
            mujoco.mjr_readPixels(None, buf, rect, self._ctx)
        finally:
            flags[:] = saved
        # float32 is exact enough here (reversed Z keeps precision far away) and
        # saves the float64 round trip: depth = d / (z + c), flipped bottom-up.
        out = np.add(buf[::-1], np.float32(self._depth_c))
        np.divide(np.float32(self._depth_d), out, out=out)
        return out

    def segmentation(self, camera: str, *, tubes_only: bool = False) -> np.ndarray:
        """(H, W) int32 labels (see :mod:`sim.scene`); background is ``LABEL_SKY``.

        Args:
            tubes_only: draw only the tubes (no ground, rocks, drifts or rover), which
                gives each tube's unoccluded silhouette.
        """
        w, h = self._prepare(camera, self._tubes_only if tubes_only else self._option)
        rect = mujoco.MjrRect(0, 0, w, h)
        scene = self._scene
        flags = scene.flags
        saved = flags.copy()
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = 1
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = 1
        try:
            mujoco.mjr_render(rect, scene, self._ctx)
            buf = np.empty((h, w, 3), np.uint8)
            mujoco.mjr_readPixels(buf, None, rect, self._ctx)
        finally:
            flags[:] = saved
        # Seg colour = scene geom index + 1; map it straight to labels.
        n = scene.ngeom
        lut = np.full(n + 2, LABEL_SKY, np.int32)
        geom_labels = self._world.geom_labels
        geom_type = mujoco.mjtObj.mjOBJ_GEOM
        for i in range(n):
            g = scene.geoms[i]
            if g.segid >= 0 and g.objtype == geom_type:
                lut[g.segid + 1] = geom_labels[g.objid]
        flipped = buf[::-1]
        ids = flipped[..., 0].astype(np.int32)
        ids |= flipped[..., 1].astype(np.int32) << 8
        if n >= 65535:
            ids |= flipped[..., 2].astype(np.int32) << 16
        np.minimum(ids, n + 1, out=ids)
        return lut[ids]

    def frame(self, camera: str, *, rgb: bool = True, depth: bool = False,
              segmentation: bool = False) -> Frame:
        """The requested images of ``camera`` plus its camera model."""
        if self._world is None:
            raise RenderError("the renderer is not bound to a world")
        return Frame(
            camera=self._world.camera_model(camera),
            rgb=self.rgb(camera) if rgb else None,
            depth_m=self.depth(camera) if depth else None,
            labels=self.segmentation(camera) if segmentation else None)
