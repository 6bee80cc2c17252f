"""Offscreen rendering of the cell's cameras: on the calling thread (one reused ``mujoco.Renderer``
per image size), or on a render thread of its own while physics steps on (:class:`RenderThread`)."""

from __future__ import annotations

import os
import queue
import threading

import mujoco
import numpy as np

from .config import RenderMode
from .errors import SimError

VISUAL_GROUP = 2
COLLISION_GROUP = 3

# Mesa's CPU rasteriser (llvmpipe, what EGL gives without a GPU) splits each frame over a thread per core;
# a 256x256 frame is too small for that to pay: on the CPU task's scene one thread took 8.0-9.4 ms of CPU
# per observation of both cameras, two 9.1-9.2 ms, at the same latency, and it leaves no rasteriser
# thread competing with a second cell or the policies. Read when the first GL context is made; a GPU
# driver ignores it.
os.environ.setdefault("LP_NUM_THREADS", "1")


class CameraRenderer:
    def __init__(self, model: mujoco.MjModel, cameras: tuple[str, ...]):
        self._model = model
        self._cameras = cameras
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._options = {mode: _scene_option(mode) for mode in ("collision", "visual")}

    def render(self, data: mujoco.MjData, camera: str, width: int, height: int, mode: RenderMode) -> np.ndarray:
        if camera not in self._cameras:
            raise SimError(f"unknown camera {camera!r}; have {self._cameras}")
        renderer = self._renderers.get((width, height))
        if renderer is None:
            renderer = mujoco.Renderer(self._model, height=height, width=width)
            self._renderers[(width, height)] = renderer
        renderer.update_scene(data, camera=camera, scene_option=self._options[mode])
        return renderer.render().copy()  # (H, W, 3) uint8

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()


def _scene_option(mode: RenderMode) -> mujoco.MjvOption:
    option = mujoco.MjvOption()
    option.geomgroup[VISUAL_GROUP] = int(mode == "visual")
    option.geomgroup[COLLISION_GROUP] = int(mode == "collision")
    return option


def outside_frustum(corners: np.ndarray, cam_pos: np.ndarray, cam_xmat: np.ndarray, fovy_deg: float,
                    aspect: float, near: float, far: float) -> np.ndarray:
    """Which boxes, given by their world ``corners`` (n, 8, 3), lie wholly outside a MuJoCo camera's
    view frustum (all eight corners beyond one of its six planes): the camera at ``cam_pos`` with axes
    ``cam_xmat`` (x right, y up, looking along -z), vertical field of view ``fovy_deg``, width/height
    ``aspect``, clip planes ``near`` and ``far`` (m)."""
    rel = (corners - cam_pos) @ cam_xmat.reshape(3, 3)  # camera frame
    x, y, depth = rel[..., 0], rel[..., 1], -rel[..., 2]
    ty = float(np.tan(np.radians(fovy_deg) / 2.0))
    tx = ty * aspect
    beyond = (depth < near, depth > far, x > tx * depth, -x > tx * depth, y > ty * depth, -y > ty * depth)
    return np.logical_or.reduce([b.all(axis=1) for b in beyond])


_BOX_CORNERS = np.array([[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)])


class FrustumCull:
    """The geoms wholly outside a camera's view, left out of its scene. They would draw no pixel (no
    shadows or reflections are rendered), but the CPU rasteriser transforms every vertex it is given:
    the wrist camera's own gripper beside and behind it is much of what it draws (its frame at the start
    pose: 3.7 ms drawn whole, 2.5 ms culled, here; the side camera sees nearly everything). Each geom is
    judged by its bounding box (``geom_aabb``, grown by ``margin_m``); planes are always drawn."""

    def __init__(self, model: mujoco.MjModel, margin_m: float = 0.001):
        self._model = model
        self._candidates = np.flatnonzero(model.geom_rbound > 0.0)  # a plane's is 0: it has no bound
        aabb = model.geom_aabb[self._candidates]
        self._corners = aabb[:, None, :3] + (aabb[:, None, 3:] + margin_m) * _BOX_CORNERS  # geom frame
        extent = float(model.stat.extent)
        self._near, self._far = float(model.vis.map.znear) * extent, float(model.vis.map.zfar) * extent

    def hidden(self, data: mujoco.MjData, camera_ids: list[int], aspect: float) -> list[np.ndarray]:
        """Per camera of ``camera_ids``, the geom ids it cannot see in ``data``'s pose (the geoms' boxes
        placed once for all of them)."""
        m, ids = self._model, self._candidates
        rot = data.geom_xmat[ids].reshape(-1, 3, 3)
        world = data.geom_xpos[ids][:, None, :] + np.einsum("gij,gkj->gki", rot, self._corners)
        return [ids[:0] if m.cam_sensorsize[c].any()  # intrinsics-based projection: not modelled, draw all
                else ids[outside_frustum(world, data.cam_xpos[c], data.cam_xmat[c], float(m.cam_fovy[c]), aspect,
                                         self._near, self._far)]
                for c in camera_ids]


_FAILED = object()
_NONE = np.empty(0, dtype=int)


class RenderThread:
    """Camera images rasterised on a thread of its own, so physics steps on meanwhile (the CPU
    rasteriser costs ~1.5-5 ms a frame, the wrist camera's culled by :class:`FrustumCull`).

    ``submit`` runs on the simulation thread: it captures every camera's scene from ``data`` at that
    instant (``mjv_updateScene``: geom poses copied out, ~0.01 ms) together with the caller's
    ``payload``. The thread, owning its own GL context, renders the captured scenes in order;
    ``finished`` hands back ``(payload, {camera: rgb})`` in submission order. At most ``depth`` jobs
    wait: a caller that submits faster than frames render blocks in ``submit`` (no frame is dropped).
    """

    def __init__(self, model: mujoco.MjModel, cameras: tuple[str, ...], mode: RenderMode, depth: int = 2,
                 cull: bool = True):
        self._model = model
        self._cull = FrustumCull(model) if cull else None
        self._cameras = cameras
        self._camera_ids = {c: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in cameras}
        self._option = _scene_option(mode)
        self._perturb = mujoco.MjvPerturb()
        # one scene per camera per job slot: a slot is reused only once its job has been rendered
        self._free: queue.Queue = queue.Queue()
        for _ in range(depth + 1):
            self._free.put({c: mujoco.MjvScene(model, maxgeom=2000) for c in cameras})
        self._jobs: queue.Queue = queue.Queue()
        self._done: queue.Queue = queue.Queue()
        self._error: BaseException | None = None
        self._pending = 0
        self._started = threading.Event()
        self._thread = threading.Thread(target=self._run, name="camera-render", daemon=True)
        self._thread.start()
        self._started.wait()
        if self._error is not None:
            raise SimError(f"render thread failed to start: {self._error}")

    @property
    def pending(self) -> int:
        """Jobs submitted and not yet handed back by ``finished``."""
        return self._pending

    def submit(self, data: mujoco.MjData, width: int, height: int, payload: object = None) -> None:
        self._raise_if_failed()
        scenes = self._free.get()
        rgba = self._model.geom_rgba
        ids = [self._camera_ids[name] for name in scenes]
        culled = self._cull.hidden(data, ids, width / height) if self._cull else [_NONE] * len(ids)
        for (name, scene), hidden in zip(scenes.items(), culled, strict=True):
            camera = mujoco.MjvCamera()
            camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
            camera.fixedcamid = self._camera_ids[name]
            # a geom of alpha 0 is left out of the scene: the culled ones for this camera, while it is built
            alpha = rgba[hidden, 3].copy()
            rgba[hidden, 3] = 0.0
            try:
                mujoco.mjv_updateScene(self._model, data, self._option, self._perturb, camera,
                                       mujoco.mjtCatBit.mjCAT_ALL, scene)
            finally:
                rgba[hidden, 3] = alpha
        self._pending += 1
        self._jobs.put((scenes, width, height, payload))

    def finished(self, wait: bool = False) -> list[tuple[object, dict[str, np.ndarray]]]:
        """Rendered jobs, oldest first; ``wait``: block until every submitted job is done."""
        out = []
        while self._pending > 0:
            try:
                item = self._done.get(block=wait, timeout=10.0 if wait else None)
            except queue.Empty:
                if wait:
                    self._raise_if_failed()
                    raise SimError("render thread did not finish a frame in 10 s") from None
                break
            self._pending -= 1
            if item is _FAILED:
                break
            out.append(item)
        self._raise_if_failed()
        return out

    def close(self) -> None:
        if self._thread.is_alive():
            self._jobs.put(None)
            self._thread.join(timeout=10.0)

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise SimError(f"render thread failed: {self._error!r}")

    def _run(self) -> None:
        try:
            width, height = self._model.vis.global_.offwidth, self._model.vis.global_.offheight
            gl = mujoco.GLContext(width, height)
            gl.make_current()
            context = mujoco.MjrContext(self._model, mujoco.mjtFontScale.mjFONTSCALE_150)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, context)
        except BaseException as exc:  # noqa: BLE001 - reported to the simulation thread
            self._error = exc
            self._started.set()
            return
        self._started.set()
        try:
            while (job := self._jobs.get()) is not None:
                scenes, w, h, payload = job
                rect = mujoco.MjrRect(0, 0, w, h)
                images = {}
                for name, scene in scenes.items():
                    rgb = np.empty((h, w, 3), dtype=np.uint8)
                    mujoco.mjr_render(rect, scene, context)
                    mujoco.mjr_readPixels(rgb, None, rect, context)
                    images[name] = np.flipud(rgb)
                self._free.put(scenes)
                self._done.put((payload, images))
        except BaseException as exc:  # noqa: BLE001
            self._error = exc
            self._done.put(_FAILED)  # wakes a waiting caller, who raises
        finally:
            context.free()
            gl.free()
