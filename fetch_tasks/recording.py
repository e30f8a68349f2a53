"""Rerun recordings of episodes: the one place ``fetchbench`` talks to rerun.

A run is one recording (application ``fetchbench``); every episode lies on its own
timeline, ``{scenario}-{seed}``, in simulated seconds: pick the episode in the
viewer's timeline menu. Nothing is static but the world frame's orientation, so one
episode's terrain, rocks and tubes never show on another's timeline. The entity
paths are stable:

======================================  ==============================================
``world``                               z-up world frame (MuJoCo's)
``world/terrain``                       textured ground mesh
``world/perceived_ground``               the planner's elevation map (``--ground perceived``)
``world/rocks``                         every rock, one mesh
``world/robot/<body>``                  rover, mast and arm links; moving ones per tick
``world/tubes/<name>``                  true tube pose (per tick) and its mesh
``world/estimates/<stage>``             estimated tubes (capsules + signed axis arrows);
                                        stage ``navcam``, ``wrist_1``, ``wrist_2``, ``used``
                                        (``oracle`` for the oracle)
``world/plan``                          the grasp plan: approach, lift and jaw arrows
``world/cameras/<camera>``              pinhole (OpenCV frame) moving with its mount
``world/cameras/<camera>/image``        the frame perception saw (JPEG)
``.../image/detections``                detector boxes with scores
``.../image/keypoints/predicted|true``  stage-2 keypoints and the true projections
``metrics/...``                         gripper width, tube lift, pose errors per stage
``events``                              what happened, as text
======================================  ==============================================

The default blueprint shows the 3D world beside the wrist camera, the NavCam pair
and the metrics below. Recording only reads the simulation: an episode gives the
same outcome recorded or not (a test checks this). Worker processes write one file
per episode; :func:`finish_recording` merges them (``rerun rrd merge``) into the
run's file.

The meshes come from :mod:`sim.meshes` (MuJoCo geoms to triangles); this module only
turns them into rerun's archetypes. The recorder renders the wrist video with the
renderer it is given (the episode's), and owns none."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from fetch_tasks.metrics import errors_to_truth
from fetch_tasks.records import Outcome
from perception.estimate import Observation, TubeEstimate
from sim.errors import FetchbenchError
from sim.meshes import TriangleMesh, body_mesh, rock_mesh, terrain_mesh
from sim.render import Renderer
from sim.scene import World
from sim.transforms import mat_to_quat, rotation_between
from sim.truth import project_keypoints

APPLICATION_ID = "fetchbench"
CAMERAS = ("navcam_left", "navcam_right", "wrist")
POSE_HZ = 25.0  # arm and tube transforms, scalars
WRIST_VIDEO_HZ = 2.0  # wrist frames between the looks (rendered only when recording)
TEXTURE_PX = 1024
TERRAIN_STRIDE = 2
JPEG_QUALITY = 85
EYE_POSITION = (0.7, -1.3, 0.9)  # the 3D view's start: beside the arm, above the ground
EYE_TARGET = (1.3, 0.0, 0.0)  # the arm's workspace
STAGE_COLOURS = {"navcam": (40, 170, 255), "wrist_1": (255, 60, 200), "wrist_2": (255, 140, 0),
                 "used": (60, 230, 60), "oracle": (60, 230, 60)}
TRUE_KP_COLOUR = (255, 255, 255)
PRED_KP_COLOUR = (255, 40, 40)
RECORD_ONLY = ("all", "failures")


def blueprint() -> rrb.Blueprint:
    """3D world beside the wrist camera; the NavCam pair and the gripper / tube plot
    below. Episodes are timelines: the menu at the bottom picks one."""
    world = rrb.Spatial3DView(
        origin="world", name="world", line_grid=False,
        eye_controls=rrb.EyeControls3D(position=EYE_POSITION, look_target=EYE_TARGET,
                                       eye_up=(0.0, 0.0, 1.0)))
    cam = {c: rrb.Spatial2DView(origin=f"world/cameras/{c}", name=c) for c in CAMERAS}
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(world, cam["wrist"], column_shares=[3, 2]),
            rrb.Horizontal(cam["navcam_left"], cam["navcam_right"], rrb.TimeSeriesView(
                origin="metrics", name="gripper and tubes (mm)",
                contents=["metrics/gripper_width_mm", "metrics/tube_lift_mm/**"])),
            row_shares=[3, 2]),
        rrb.BlueprintPanel(state="expanded"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"))


def timeline_name(scenario: str, seed: int) -> str:
    """The timeline of one episode."""
    return f"{scenario}-{seed}"


class EpisodeRecorder:
    """Logs one episode of one world to a rerun recording (a file or a viewer).

    Use :meth:`to_file` (or pass a stream to the constructor), then hand
    :meth:`step_hook` to the pickup, :meth:`perception` to the estimator's stages,
    :meth:`plan` to the planner and :meth:`outcome` at the end; :meth:`close`.

    ``renderer`` draws the wrist video between the looks; it is the caller's (bound to
    ``world`` when used) and stays open after :meth:`close`.
    """

    def __init__(self, stream: rr.RecordingStream, world: World, renderer: Renderer, *,
                 wrist_video_hz: float = WRIST_VIDEO_HZ) -> None:
        self.rec = stream
        self.world = world
        self.renderer = renderer
        self.timeline = timeline_name(world.scenario.name, world.seed)
        stream.set_log_time_enabled(False)  # wall-clock time would mix the episodes
        # The SDK keeps the time per thread and recording id, and a run's episodes share
        # the id: without this, an episode's rows also carry the previous one's time.
        stream.reset_time()
        self.wrist_video_hz = wrist_video_hz
        self._last_pose_t = -np.inf
        self._last_video_t = -np.inf
        m = world.model
        self._moving = [b for b in range(1, m.nbody) if m.body_weldid[b] != 0]
        self._tube_bodies = {t.body_id for t in world.tubes}
        self._log_world()

    @classmethod
    def to_file(cls, path: Path, world: World, renderer: Renderer, *,
                recording_id: str | None = None, **kw) -> EpisodeRecorder:
        """A recorder writing ``path`` (an ``.rrd`` with the default blueprint).

        ``recording_id``: the run's (episodes merged later must share it); default:
        the episode's timeline name."""
        path.parent.mkdir(parents=True, exist_ok=True)
        rid = recording_id or timeline_name(world.scenario.name, world.seed)
        rec = rr.RecordingStream(APPLICATION_ID, recording_id=rid)
        rec.save(str(path), default_blueprint=blueprint())
        return cls(rec, world, renderer, **kw)

    # -- time ---------------------------------------------------------------------------
    def _now(self) -> None:
        self.rec.set_time(self.timeline, duration=float(self.world.data.time))

    # -- the world, at t = 0 of the episode's timeline ----------------------------------
    def _log_world(self) -> None:
        rec, w = self.rec, self.world
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._now()  # the world is logged at t = 0 of the episode's timeline, not static
        rec.log("world/terrain", _mesh3d(terrain_mesh(w, TERRAIN_STRIDE, TEXTURE_PX)))
        rocks = rock_mesh(w)
        if rocks is not None:
            rec.log("world/rocks", _mesh3d(rocks))
        m = w.model
        for b in range(1, m.nbody):
            mesh = body_mesh(m, b)
            if mesh is None:
                continue
            path = self._body_path(b)
            rec.log(f"{path}/mesh", _mesh3d(mesh))
            if b not in self._moving:
                rec.log(path, _transform(w.data.xpos[b], w.data.xmat[b].reshape(3, 3)))
        for cam in CAMERAS:
            cm = w.camera_model(cam)
            rec.log(f"world/cameras/{cam}", rr.Pinhole(
                image_from_camera=cm.K, resolution=[cm.width, cm.height],
                image_plane_distance=0.25 if cam == "wrist" else 0.5))
            if cam != "wrist":
                rec.log(f"world/cameras/{cam}", _transform(cm.T_world_cam[:3, 3],
                                                           cm.T_world_cam[:3, :3]))
        self._log_poses()

    def _body_path(self, b: int) -> str:
        m = self.world.model
        name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body_{b}"
        group = "tubes" if b in self._tube_bodies else "robot"
        return f"world/{group}/{name}"

    def _log_poses(self) -> None:
        rec, w = self.rec, self.world
        d = w.data
        for b in self._moving:
            rec.log(self._body_path(b), _transform(d.xpos[b], d.xmat[b].reshape(3, 3)))
        cm = w.camera_model("wrist")
        rec.log("world/cameras/wrist", _transform(cm.T_world_cam[:3, 3], cm.T_world_cam[:3, :3]))
        fingers = sum(float(d.joint(j).qpos[0]) for j in ("finger_left", "finger_right"))
        rec.log("metrics/gripper_width_mm", rr.Scalars(fingers * 1000))
        for t in w.tubes:
            lift = float(d.xpos[t.body_id][2] - t.T_world_tube_rest[2, 3])
            rec.log(f"metrics/tube_lift_mm/{t.name}", rr.Scalars(lift * 1000))

    # -- hooks --------------------------------------------------------------------------
    def step_hook(self, world: World) -> None:
        """Called after every control tick: poses at :data:`POSE_HZ`, wrist frames at
        ``wrist_video_hz`` (simulated time)."""
        t = float(world.data.time)
        if t - self._last_pose_t >= 1.0 / POSE_HZ - 1e-9:
            self._last_pose_t = t
            self._now()
            self._log_poses()
        if self.wrist_video_hz > 0 and t - self._last_video_t >= 1.0 / self.wrist_video_hz - 1e-9:
            self._last_video_t = t
            self._now()
            self.renderer.bind(world)
            frame = self.renderer.frame("wrist")
            self._log_image("wrist", frame.rgb)
            # Detections belong to the look frames only; the truth follows the video.
            self._clear_overlays("wrist")
            self._log_true_keypoints("wrist", frame.camera)

    def observation(self, obs: Observation) -> None:
        """Camera frames alone (the oracle's episodes: what the cameras saw)."""
        self._now()
        for cam, frame in obs.view_frames.items():
            self._log_image(cam, frame.rgb)
            self._log_true_keypoints(cam, frame.camera)

    def perception(self, stage: str, obs: Observation, views: dict, estimates: list[TubeEstimate],
                   chosen: TubeEstimate | None = None) -> None:
        """One perception stage: its frames, the detections and keypoints per camera
        (``views``: camera -> ViewResults), the estimates in 3D and their errors."""
        self._now()
        self._log_poses()
        for cam, frame in obs.view_frames.items():
            self._log_image(cam, frame.rgb)
            base = f"world/cameras/{cam}/image"
            vs = views.get(cam, [])
            if vs:
                boxes = np.array([v.detection.box_xyxy for v in vs], float)
                self.rec.log(f"{base}/detections", rr.Boxes2D(
                    array=boxes, array_format=rr.Box2DFormat.XYXY,
                    labels=[f"{v.detection.score:.2f}" + ("" if v.T_world_tube is not None
                                                           else " no PnP") for v in vs],
                    colors=[(255, 220, 0) if v.T_world_tube is not None else (160, 160, 160)
                            for v in vs]))
                kps = [v.keypoints_uv for v in vs]
                self.rec.log(f"{base}/keypoints/predicted", rr.Points2D(
                    np.concatenate(kps), radii=2.5, colors=PRED_KP_COLOUR,
                    keypoint_ids=np.concatenate([np.arange(len(k)) for k in kps])))
            else:
                self._clear_overlays(cam)
            self._log_true_keypoints(cam, frame.camera)
        self.estimates(stage, estimates if chosen is None else [chosen])

    def ground(self, emap) -> None:
        """The perceived elevation map (:class:`perception.ground.ElevationMap`) as points
        under ``world/perceived_ground``, next to the true terrain: cells the NavCams saw
        in sand, filled cells grey, obstacle cells red; its error to the true terrain
        (``metrics``) is scored here, outside the planner."""
        self._now()
        X, Y = emap.cell_centres()
        Z = emap.surface
        colours = np.where(emap.obstacle[..., None], np.array([220, 40, 40], np.uint8),
                           np.where(emap.observed[..., None], np.array([250, 200, 120], np.uint8),
                                    np.array([120, 120, 120], np.uint8)))
        pts = np.stack([X, Y, Z], axis=-1).reshape(-1, 3)
        self.rec.log("world/perceived_ground", rr.Points3D(
            pts, colors=colours.reshape(-1, 3), radii=emap.cell_m * 0.35))
        seen = emap.observed & ~emap.obstacle
        err = (emap.ground - self.world.terrain.height_at(X, Y))[seen] * 1000
        if err.size:
            self.rec.log("metrics/perceived_ground_error_mm/median",
                         rr.Scalars(float(np.median(np.abs(err)))))

    def estimates(self, stage: str, estimates: list[TubeEstimate]) -> None:
        """Estimated tubes as capsules with their signed axes; errors to the nearest true tube."""
        self._now()
        path = f"world/estimates/{stage}"
        if not estimates:
            self.rec.log(path, rr.Clear(recursive=True))
            return
        g = self.world.geometry
        colour = STAGE_COLOURS.get(stage, (200, 200, 200))
        half = g.length_m / 2
        quats = [_quat_xyzw(rotation_between(np.array([0.0, 0.0, 1.0]), e.axis_world))
                 for e in estimates]
        self.rec.log(path, rr.Capsules3D(
            lengths=[g.length_m - g.outer_diameter_m] * len(estimates),
            radii=[g.outer_diameter_m / 2] * len(estimates),
            translations=[e.centre_world - e.axis_world * (half - g.outer_diameter_m / 2)
                          for e in estimates],
            quaternions=quats, colors=[colour] * len(estimates),
            labels=[f"{e.source} {e.confidence:.2f}" for e in estimates], show_labels=False))
        self.rec.log(f"{path}/axis", rr.Arrows3D(
            origins=[e.centre_world for e in estimates],
            vectors=[e.axis_world * 0.12 for e in estimates], colors=[colour] * len(estimates)))
        best = estimates[0]
        err = errors_to_truth(best, self._nearest_truth(best.centre_world))
        self.rec.log(f"metrics/position_error_mm/{stage}", rr.Scalars(err["position_error_mm"]))
        self.rec.log(f"metrics/axis_error_deg/{stage}", rr.Scalars(err["axis_error_deg"]))

    def plan(self, plan) -> None:
        """The grasp plan (:class:`fetch_tasks.grasp.GraspPlan`): look -> pregrasp -> grasp
        -> lift as arrows, and the jaws' closing direction at the grasp."""
        self._now()
        pts = [plan.T_look[:3, 3], plan.T_pregrasp[:3, 3], plan.T_grasp[:3, 3],
               plan.T_lift[:3, 3]]
        origins = pts[:-1]
        vectors = [b - a for a, b in zip(pts[:-1], pts[1:], strict=True)]
        y = plan.T_grasp[:3, 1] * 0.04
        c = plan.T_grasp[:3, 3]
        self.rec.log("world/plan", rr.Arrows3D(
            origins=[*origins, c + y, c - y], vectors=[*vectors, -y * 0.6, y * 0.6],
            colors=[(255, 170, 0), (255, 120, 0), (80, 255, 80), (255, 255, 0), (255, 255, 0)],
            labels=["to pregrasp", "descend", "lift", "jaw", "jaw"], show_labels=False))

    def event(self, text: str, level: str = rr.TextLogLevel.INFO) -> None:
        self._now()
        self.rec.log("events", rr.TextLog(text, level=level))

    def outcome(self, outcome: Outcome) -> None:
        """The episode's :class:`~fetch_tasks.records.Outcome` as the last event."""
        verdict = "success" if outcome.success else f"failure: {outcome.failure}"
        self.event(f"{verdict} ({outcome.detail}); estimate {outcome.estimate_source or ''} "
                   f"{outcome.position_error_mm} mm / {outcome.axis_error_deg} deg off",
                   rr.TextLogLevel.INFO if outcome.success else rr.TextLogLevel.WARN)
        self._log_poses()

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()

    # -- helpers ------------------------------------------------------------------------
    def _log_image(self, cam: str, rgb: np.ndarray) -> None:
        self.rec.log(f"world/cameras/{cam}/image",
                     rr.Image(np.ascontiguousarray(rgb)).compress(jpeg_quality=JPEG_QUALITY))

    def _clear_overlays(self, cam: str) -> None:
        """No detections or predicted keypoints on this camera's latest frame."""
        base = f"world/cameras/{cam}/image"
        self.rec.log(f"{base}/detections", rr.Clear(recursive=False))
        self.rec.log(f"{base}/keypoints/predicted", rr.Clear(recursive=False))

    def _log_true_keypoints(self, cam: str, camera) -> None:
        pts = []
        for t in self.world.tubes:
            _, uv = project_keypoints(self.world.geometry, self.world.tube_pose(t.index), camera,
                                      "axis")
            ok = np.isfinite(uv).all(axis=1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & \
                (uv[:, 0] < camera.width) & (uv[:, 1] < camera.height)
            pts.append(uv[ok])
        pts = np.concatenate(pts) if pts else np.zeros((0, 2))
        self.rec.log(f"world/cameras/{cam}/image/keypoints/true",
                     rr.Points2D(pts, radii=2.0, colors=TRUE_KP_COLOUR))

    def _nearest_truth(self, p: np.ndarray) -> np.ndarray:
        poses = [t.T_world_tube_rest for t in self.world.tubes]
        return min(poses, key=lambda T: float(np.linalg.norm(T[:3, 3] - p)))


# -- rerun archetypes --------------------------------------------------------------------
def _transform(t: np.ndarray, R: np.ndarray) -> rr.Transform3D:
    return rr.Transform3D(translation=np.asarray(t, float), mat3x3=np.asarray(R, float))


def _quat_xyzw(R: np.ndarray) -> np.ndarray:
    return mat_to_quat(R)[[1, 2, 3, 0]]  # rerun takes x, y, z, w


def _mesh3d(mesh: TriangleMesh) -> rr.Mesh3D:
    return rr.Mesh3D(vertex_positions=mesh.vertices, triangle_indices=mesh.faces,
                     vertex_colors=mesh.vertex_colours, vertex_texcoords=mesh.texcoords,
                     albedo_texture=mesh.texture)


# -- files --------------------------------------------------------------------------------
def part_path(parts_dir: Path, scenario: str, seed: int) -> Path:
    """Where a worker writes one episode's recording before the run merges them."""
    return parts_dir / f"{scenario}-{seed}.rrd"


def finish_recording(parts_dir: Path, records: list[Outcome], out: Path, *, only: str = "all",
                     append: bool = False) -> tuple[int, int]:
    """Merges the episodes' recordings (in ``records``' order; ``only='failures'`` keeps
    the failed ones) into ``out`` and removes ``parts_dir``; returns (episodes, bytes).

    ``append`` adds them after what ``out`` already holds (a resumed run)."""
    if only not in RECORD_ONLY:
        raise ValueError(f"only={only!r}; allowed: {', '.join(RECORD_ONLY)}")
    parts = [p for p in (part_path(parts_dir, r.scenario, r.seed) for r in records
                         if only == "all" or not r.success) if p.is_file()]
    inputs = ([out] if append and out.is_file() else []) + parts
    if inputs:
        merge_recordings(inputs, out)
    shutil.rmtree(parts_dir, ignore_errors=True)
    return len(parts), out.stat().st_size if out.is_file() else 0


def merge_recordings(inputs: list[Path], out: Path) -> None:
    """``rerun rrd merge``: one file holding every recording of ``inputs`` (a plain
    concatenation of ``.rrd`` files fails rerun's checksums)."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp")
    cmd = [sys.executable, "-m", "rerun", "rrd", "merge", *map(str, inputs), "-o", str(tmp)]
    done = subprocess.run(cmd, capture_output=True, text=True)
    if done.returncode != 0 or not tmp.is_file():
        tail = (done.stderr or done.stdout).strip().splitlines()[-3:]
        raise FetchbenchError(f"could not merge the episode recordings into {out} "
                              f"(`{' '.join(cmd[2:])}` exited {done.returncode}: "
                              f"{' / '.join(tail)}); the parts are in {inputs[-1].parent}")
    tmp.replace(out)


def spawn_viewer(path: Path) -> None:
    """Opens ``path`` in the rerun viewer (a separate process that outlives this one)."""
    cmd = [sys.executable, "-m", "rerun", str(path)]
    try:
        subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    except OSError as exc:
        raise FetchbenchError(f"could not start the rerun viewer ({exc}); the recording is "
                              f"in {path}: open it with `rerun {path}`") from None
