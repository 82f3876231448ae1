"""The 3D episode viewer (viser): draws :class:`~testbed.data.recording.Frame` s of one scene.

:class:`EpisodeViewer` observes and never drives: a replay (:class:`ReplayController`, fed from a
recording) and a live loop (``testbed demo``) both call ``viewer.update(frame)`` once per step.
World frame with z up, metres. What it draws:

- static: floor grid over the bounds, the boundary and obstacles extruded, regions (translucent, named),
  the robot's goal;
- per step: pedestrians as one batched mesh of cylinders (coloured by flow or speed; one batched
  update per frame), history trails, predicted futures as lines fading along the horizon: by
  default each pedestrian's most likely mode only (:func:`mode_likelihoods`: the predictors give
  K unweighted modes, so a mode's likelihood is its kernel density among the K), all K modes of the
  picked pedestrian faded by likelihood, and every pedestrian's modes behind the "All modes for
  everyone" toggle (the first ``max_modes``, faded by likelihood), the robot with its planned path and sensor range, and for the picked pedestrian
  its selected in-context examples in place (past solid, future light; red = most similar) with
  their similarity rank;
- GUI: layer toggles, colour mode, trail length, modes shown, a pedestrian picker (dropdown or click),
  a metrics panel.

Example (replay; ``testbed view FILE`` does this)::

    server = viser.ViserServer(host="127.0.0.1", port=8080)
    recording = read_recording("runs/ep/episode.npz")
    viewer = EpisodeViewer(server, recording.scene, robot=recording.robot)
    replay = ReplayController(server, viewer, recording)   # timeline, play/pause, speed (testbed.viz.replay)

Live: build the viewer the same way and call ``viewer.update(Frame.from_state(state, step, ...))``
after each step.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from testbed import K_MODES, T_OBS
from testbed.data.recording import Frame, RobotSpec
from testbed.predict.modes import mode_likelihoods  # re-exported: part of the viewer API
from testbed.viz import meshes

__all__ = ["ViewerConfig", "EpisodeViewer", "mode_likelihoods", "prediction_segments", "pick_pedestrian",
           "metrics_markdown", "OBSTACLE_RGB", "ROBOT_RGB"]

OBSTACLE_RGB = (150, 120, 95)
ROBOT_RGB = (20, 20, 20)
PLAN_RGB = (230, 30, 160)
BOUNDARY_RGB = (110, 110, 110)
REGION_RGB = (120, 190, 120)
NO_PEDESTRIAN = "none"


@dataclass
class ViewerConfig:
    """Initial viewer settings (the GUI changes them live).

    trail_steps: history trail length [steps]; all_modes: draw every pedestrian's modes (default
    False: each one's most likely mode, all K for the picked pedestrian); max_modes: modes drawn per
    pedestrian with ``all_modes`` (the first ``max_modes`` of K; the GUI slider goes up to K);
    color_by: "flow" or "speed"; pedestrian_height, obstacle_height, boundary_height [m];
    show_*: initial layer visibility.
    """

    trail_steps: int = 10
    all_modes: bool = False
    max_modes: int = 6
    color_by: str = "flow"
    pedestrian_height: float = 1.7
    obstacle_height: float = 1.0
    boundary_height: float = 0.3
    show_trails: bool = True
    show_predictions: bool = True
    show_examples: bool = True
    show_robot: bool = True
    show_regions: bool = True

    def __post_init__(self):
        if self.color_by not in ("flow", "speed"):
            raise ValueError(f"ViewerConfig.color_by must be 'flow' or 'speed', got {self.color_by!r}")
        if self.trail_steps < 0 or self.max_modes < 0:
            raise ValueError(f"ViewerConfig: trail_steps ({self.trail_steps}) and max_modes ({self.max_modes}) "
                             "must be >= 0")


class _Lines:
    """One line-segments node whose segment count changes per frame: redrawn by re-adding it."""

    def __init__(self, server, name: str, thickness: float, visible: bool = True):
        self.server, self.name, self.thickness, self.visible = server, name, thickness, visible
        self.handle = None

    def draw(self, segments: np.ndarray, colors) -> None:
        segments = np.asarray(segments, np.float32).reshape(-1, 2, 3)
        if len(segments) == 0 or not self.visible:
            if self.handle is not None:
                self.handle.visible = False
            return
        colors = np.asarray(colors, dtype=np.uint8)
        if colors.shape == (len(segments), 3):
            colors = np.repeat(colors[:, None], 2, axis=1)
        self.handle = self.server.scene.add_line_segments(self.name, segments, colors, thickness=self.thickness)


class EpisodeViewer:
    """Draws one scene and, on :meth:`update`, one step of an episode into a viser server.

    server: a ``viser.ViserServer``; scene: :class:`~testbed.scene.Scene`; robot: its fixed properties
    (None: no robot); example_past_steps: observed points at the start of each in-context example;
    gui: add the layer, picker and metrics panels (off for HTML export).
    """

    def __init__(self, server, scene, robot: RobotSpec | None = None, options: ViewerConfig | None = None,
                 example_past_steps: int = T_OBS, gui: bool = True):
        self.server = server
        self.scene = scene
        self.robot = robot
        self.options = options or ViewerConfig()
        self.example_past_steps = int(example_past_steps)
        self.selected: int | None = None
        self.outcome: str | None = None
        self.frame: Frame | None = None
        self._history: list[Frame] = []
        self._lock = threading.RLock()
        self._capacity = 0
        self._peds = None
        self._labels: list = []
        self._gui = {}
        server.scene.set_up_direction("+z")
        self._add_static()
        self._add_dynamic_nodes()
        if gui:
            self._add_gui()
        self._set_camera()

    # -- static scene -----------------------------------------------------------------------------

    def _add_static(self) -> None:
        scene, opt, sc = self.scene, self.options, self.server.scene
        b = scene.bounds
        cx, cy = (b.xmin + b.xmax) / 2, (b.ymin + b.ymax) / 2
        sc.add_grid("/floor", width=b.width, height=b.height, position=(cx, cy, 0.0), plane="xy",
                    cell_size=1.0, section_size=5.0, plane_color=(250, 250, 248), plane_opacity=1.0,
                    cell_color=(215, 215, 215), section_color=(170, 170, 170))
        boundary = b.to_shapely().buffer(0.15, join_style="mitre").difference(b.to_shapely())
        v, f = meshes.extrude(boundary, opt.boundary_height)
        sc.add_mesh_simple("/boundary", v, f, color=BOUNDARY_RGB, flat_shading=True, side="double")
        if scene.obstacles:
            v, f = meshes.merge_meshes(meshes.extrude(o.to_shapely(), opt.obstacle_height) for o in scene.obstacles)
            sc.add_mesh_simple("/obstacles", v, f, color=OBSTACLE_RGB, flat_shading=True, side="double")
        self._regions = []
        for k, region in enumerate(scene.regions):
            geom = region.to_shapely()
            v, f = meshes.floor_patch(geom, z=0.005)
            fill = sc.add_mesh_simple(f"/regions/{k}/fill", v, f, color=REGION_RGB, opacity=0.25, side="double")
            outline = sc.add_line_segments(f"/regions/{k}/outline",
                                           meshes.polyline_segments(np.asarray(geom.exterior.coords), z=0.01),
                                           REGION_RGB, thickness=0.03)
            label = sc.add_label(f"/regions/{k}/label", region.name, position=(*region.center, 0.05),
                                 anchor="center-center", font_screen_scale=0.8)
            self._regions += [fill, outline, label]
        if self.robot is not None and self.robot.goal is not None:
            gx, gy = self.robot.goal
            r = self.robot.goal_radius or 0.3
            self._regions.append(sc.add_line_segments("/robot_goal/ring", meshes.circle_segments((gx, gy), r),
                                                      PLAN_RGB, thickness=0.05))
            self._regions.append(sc.add_label("/robot_goal/label", "robot goal", position=(gx, gy, 0.3),
                                              anchor="bottom-center"))

    def _set_camera(self) -> None:
        b = self.scene.bounds
        cx, cy = (b.xmin + b.xmax) / 2, (b.ymin + b.ymax) / 2
        extent = max(b.width, b.height)
        shift = 0.12 * extent  # look a little right of the centre: the GUI panel covers the right side
        self.server.initial_camera.up = (0.0, 0.0, 1.0)
        self.server.initial_camera.look_at = (cx + shift, cy, 0.0)
        self.server.initial_camera.fov = np.radians(40.0)  # little perspective lean on upright people
        self.server.initial_camera.position = (cx + shift, cy - 0.8 * extent, 1.45 * extent)

    # -- dynamic nodes ----------------------------------------------------------------------------

    def _add_dynamic_nodes(self) -> None:
        sc, opt = self.server.scene, self.options
        self._cyl = meshes.unit_cylinder(16)
        self._trails = _Lines(self.server, "/trails", 0.04, opt.show_trails)
        self._predictions = _Lines(self.server, "/predictions", 0.025, opt.show_predictions)
        self._examples = _Lines(self.server, "/examples", 0.05, opt.show_examples)
        self._highlight = _Lines(self.server, "/selected", 0.06)
        self._plan = _Lines(self.server, "/robot/plan", 0.06, opt.show_robot)
        self._robot = self._sensor = None
        if self.robot is not None:
            v, f = self._cyl
            self._robot = sc.add_mesh_simple("/robot/body", v * [self.robot.radius, self.robot.radius, 0.6], f,
                                             color=ROBOT_RGB, visible=False)
            if self.robot.sensor_range:
                self._sensor = sc.add_line_segments("/robot/sensor", meshes.circle_segments((0, 0), self.robot.sensor_range,
                                                                                            segments=96),
                                                    (60, 60, 60), thickness=0.03, visible=False)
        self._ensure_capacity(max(16, self.scene.sim.max_population))

    def _ensure_capacity(self, n: int) -> None:
        """(Re)create the pedestrians' batched mesh with room for ``n`` instances (unused ones have scale 0)."""
        if n <= self._capacity:
            return
        cap = max(n, 2 * self._capacity)
        v, f = self._cyl
        self._peds = self.server.scene.add_batched_meshes_simple(
            "/pedestrians", v, f, batched_wxyzs=np.tile([1.0, 0, 0, 0], (cap, 1)),
            batched_positions=np.zeros((cap, 3)), batched_scales=np.zeros((cap, 3)),
            batched_colors=np.full((cap, 3), 128, np.uint8), lod="off", cast_shadow=False)
        self._peds.on_click(self._on_click)
        self._capacity = cap

    # -- GUI ----------------------------------------------------------------------------------------

    def _add_gui(self) -> None:
        gui, opt = self.server.gui, self.options
        g = self._gui
        with gui.add_folder("Layers", order=40, expand_by_default=False):
            g["trails"] = gui.add_checkbox("History trails", opt.show_trails)
            g["predictions"] = gui.add_checkbox("Predicted futures", opt.show_predictions)
            g["all_modes"] = gui.add_checkbox("All modes for everyone", opt.all_modes)
            g["examples"] = gui.add_checkbox("In-context examples", opt.show_examples)
            g["robot"] = gui.add_checkbox("Robot plan and sensor", opt.show_robot)
            g["regions"] = gui.add_checkbox("Regions and goals", opt.show_regions)
            g["color_by"] = gui.add_dropdown("Colour by", ("flow", "speed"), initial_value=opt.color_by)
            g["trail_steps"] = gui.add_slider("Trail [steps]", 0, 50, 1, opt.trail_steps)
            g["max_modes"] = gui.add_slider("Modes shown", 0, K_MODES, 1, min(opt.max_modes, K_MODES))
        with gui.add_folder("Pedestrian", order=30):
            g["pick"] = gui.add_dropdown("Pick (or click one)", (NO_PEDESTRIAN,), initial_value=NO_PEDESTRIAN)
            g["pick_info"] = gui.add_markdown("Pick a pedestrian to see its in-context examples.")
        with gui.add_folder("Metrics", order=20):
            g["metrics"] = gui.add_markdown("")
        for key in ("trails", "predictions", "all_modes", "examples", "robot", "regions", "color_by", "trail_steps", "max_modes"):
            g[key].on_update(lambda _event: self._apply_gui())
        g["pick"].on_update(lambda _event: self._on_pick())

    def _apply_gui(self) -> None:
        g, opt = self._gui, self.options
        opt.show_trails = g["trails"].value
        opt.show_predictions = g["predictions"].value
        opt.all_modes = g["all_modes"].value
        opt.show_examples = g["examples"].value
        opt.show_robot = g["robot"].value
        opt.show_regions = g["regions"].value
        opt.color_by = g["color_by"].value
        opt.trail_steps = int(g["trail_steps"].value)
        opt.max_modes = int(g["max_modes"].value)
        for handle in self._regions:
            handle.visible = opt.show_regions
        self.redraw()

    def _on_pick(self) -> None:
        value = self._gui["pick"].value
        self.select(None if value == NO_PEDESTRIAN else int(value))

    def _on_click(self, event) -> None:
        """Pick the pedestrian whose cylinder the click ray hits first."""
        frame = self.frame
        if frame is None or len(frame.ids) == 0:
            return
        o, d = np.asarray(event.ray_origin, float), np.asarray(event.ray_direction, float)
        ped = pick_pedestrian(o, d, frame.positions, frame.radii, self.options.pedestrian_height)
        self.select(None if ped is None else int(frame.ids[ped]))

    def select(self, ped_id: int | None) -> None:
        """Show ``ped_id``'s in-context examples and highlight it (None: nobody)."""
        with self._lock:
            self.selected = ped_id
            pick = self._gui.get("pick")
            if pick is not None:
                value = NO_PEDESTRIAN if ped_id is None else str(ped_id)
                if value not in pick.options:
                    pick.options = (*pick.options, value)
                if pick.value != value:
                    pick.value = value
            self.redraw()

    # -- per frame ----------------------------------------------------------------------------------

    def seed_history(self, frames) -> None:
        """Replace the trail history with ``frames`` (oldest first), e.g. after a jump in a replay."""
        with self._lock:
            self._history = list(frames)

    def update(self, frame: Frame) -> None:
        """Draw ``frame``; consecutive steps extend the trails, any other step restarts them."""
        with self._lock:
            last = self._history[-1].step if self._history else None
            if last is not None and frame.step != last + 1 and frame.step != last:
                self._history = []
            if not self._history or self._history[-1].step != frame.step:
                self._history.append(frame)
            self._history = self._history[-(max(self.options.trail_steps, 50) + 1):]
            self.frame = frame
            self.redraw()

    def set_outcome(self, outcome: str | None) -> None:
        """The episode's outcome, shown in the metrics panel."""
        self.outcome = outcome
        self.redraw()

    def redraw(self) -> None:
        """Redraw the current frame with the current options (one batched update per node)."""
        with self._lock:
            frame = self.frame
            if frame is None:
                return
            with self.server.atomic():
                self._draw_pedestrians(frame)
                self._draw_trails()
                self._draw_predictions(frame)
                self._draw_selected(frame)
                self._draw_robot(frame)
            self._draw_panels(frame)

    def pedestrian_colors(self, frame: Frame) -> np.ndarray:
        """RGB ``(N, 3)`` uint8 of the pedestrians in ``frame`` under the current colour mode."""
        if self.options.color_by == "speed":
            return meshes.speed_colors(np.linalg.norm(frame.velocities, axis=1))
        return meshes.flow_colors(frame.flow)

    def _draw_pedestrians(self, frame: Frame) -> None:
        n, h = len(frame.ids), self.options.pedestrian_height
        self._ensure_capacity(n)
        cap = self._capacity
        positions = np.zeros((cap, 3), np.float32)
        scales = np.zeros((cap, 3), np.float32)
        colors = np.full((cap, 3), 128, np.uint8)
        positions[:n, :2] = frame.positions
        scales[:n] = np.c_[frame.radii, frame.radii, np.full(n, h)]
        colors[:n] = self.pedestrian_colors(frame)
        if self.selected is not None:
            colors[:n][frame.ids == self.selected] = (255, 215, 0)
        self._peds.batched_positions = positions
        self._peds.batched_scales = scales
        self._peds.batched_colors = colors

    def _draw_trails(self) -> None:
        self._trails.visible = self.options.show_trails
        steps = self.options.trail_steps
        frames = self._history[-(steps + 1):] if steps > 0 else []
        segs, cols = [], []
        for age, (a, b) in enumerate(zip(frames[:-1], frames[1:])):
            _, ia, ib = np.intersect1d(a.ids, b.ids, assume_unique=True, return_indices=True)
            if len(ia) == 0:
                continue
            seg = np.zeros((len(ia), 2, 3), np.float32)
            seg[:, 0, :2], seg[:, 1, :2] = a.positions[ia], b.positions[ib]
            seg[:, :, 2] = 0.05
            segs.append(seg)
            base = meshes.flow_colors(b.flow[ib]) if self.options.color_by == "flow" else \
                meshes.speed_colors(np.linalg.norm(b.velocities[ib], axis=1))
            cols.append(meshes.fade(base, 0.75 * (1 - (age + 1) / max(len(frames) - 1, 1))))
        self._trails.draw(np.concatenate(segs) if segs else np.zeros((0, 2, 3)),
                          np.concatenate(cols) if cols else np.zeros((0, 3)))

    def _draw_predictions(self, frame: Frame) -> None:
        pred = frame.predictions
        self._predictions.visible = self.options.show_predictions
        if pred is None or len(pred.ids) == 0:
            self._predictions.draw(np.zeros((0, 2, 3)), np.zeros((0, 3)))
            return
        segs, cols = prediction_segments(pred.modes, self._positions_of(frame, pred.ids, fallback=pred.modes[:, 0, 0]),
                                         self._colors_of(frame, pred.ids), pred.ids == self.selected
                                         if self.selected is not None else np.zeros(len(pred.ids), bool),
                                         all_modes=self.options.all_modes, max_modes=self.options.max_modes)
        self._predictions.draw(segs, cols)

    def _draw_selected(self, frame: Frame) -> None:
        for label in self._labels:
            label.remove()
        self._labels = []
        sel = self.selected
        present = sel is not None and bool(np.any(frame.ids == sel))
        if not present:
            self._highlight.draw(np.zeros((0, 2, 3)), np.zeros((0, 3)))
            self._examples.draw(np.zeros((0, 2, 3)), np.zeros((0, 3)))
            return
        i = int(np.flatnonzero(frame.ids == sel)[0])
        ring = meshes.circle_segments(frame.positions[i], frame.radii[i] + 0.15, z=0.03, segments=32)
        parts, cols = [ring], [np.full((len(ring), 3), (255, 190, 0), np.uint8)]
        if frame.goals is not None and np.isfinite(frame.goals[i]).all():
            parts.append(meshes.polyline_segments(np.stack([frame.positions[i], frame.goals[i]]), z=0.03))
            cols.append(np.array([[200, 160, 0]], np.uint8))
        self._highlight.draw(np.concatenate(parts), np.concatenate(cols))
        ex = None if frame.examples is None else frame.examples.of(sel)
        self._examples.visible = self.options.show_examples
        if ex is None or len(ex) == 0 or not self.options.show_examples:
            self._examples.draw(np.zeros((0, 2, 3)), np.zeros((0, 3)))
            return
        past = self.example_past_steps
        count = int(ex.rank.max()) + 1
        rgb = meshes.rank_colors(ex.rank, count)  # (E, 3)
        segs, cols = [], []
        for e in range(len(ex)):
            traj = ex.trajectories[e]
            s = meshes.polyline_segments(traj, z=0.12)
            light = np.where(np.arange(len(s)) >= past - 1, 0.55, 0.0)  # future drawn lighter
            segs.append(s)
            cols.append(meshes.fade(np.broadcast_to(rgb[e], (len(s), 3)).astype(float), light))
            where = traj[min(past, len(traj)) - 1]
            score = "" if not np.isfinite(ex.similarity[e]) else f" ({ex.similarity[e]:.2f})"
            self._labels.append(self.server.scene.add_label(f"/examples_rank/{e}", f"#{ex.rank[e] + 1}{score}",
                                                            position=(*where, 0.2), font_screen_scale=0.7))
        self._examples.draw(np.concatenate(segs), np.concatenate(cols))

    def _draw_robot(self, frame: Frame) -> None:
        on = self.options.show_robot
        have = self._robot is not None and frame.robot_position is not None
        if self._robot is not None:
            self._robot.visible = have
            if have:
                self._robot.position = (*frame.robot_position, 0.0)
        if self._sensor is not None:
            self._sensor.visible = have and on
            if have:
                self._sensor.position = (*frame.robot_position, 0.0)
        self._plan.visible = on
        plan = frame.plan if frame.plan is not None and len(frame.plan) > 0 else None
        if plan is not None and have:
            plan = np.concatenate([frame.robot_position[None], plan])
        self._plan.draw(meshes.polyline_segments(plan, z=0.1) if plan is not None and len(plan) > 1
                        else np.zeros((0, 2, 3)), PLAN_RGB)

    def _draw_panels(self, frame: Frame) -> None:
        g = self._gui
        if not g:
            return
        ids = [NO_PEDESTRIAN] + [str(i) for i in np.sort(frame.ids)]
        if self.selected is not None and str(self.selected) not in ids:
            ids.append(str(self.selected))
        if tuple(ids) != tuple(g["pick"].options):
            g["pick"].options = tuple(ids)
        g["metrics"].content = metrics_markdown(frame, self.outcome)
        g["pick_info"].content = self._pick_markdown(frame)

    def _pick_markdown(self, frame: Frame) -> str:
        if self.selected is None:
            return "Pick a pedestrian to see its in-context examples."
        if not np.any(frame.ids == self.selected):
            return f"Pedestrian {self.selected} is not in the scene at this step."
        if frame.examples is None:
            return f"Pedestrian {self.selected}: this recording has no in-context examples."
        ex = frame.examples.of(self.selected)
        if len(ex) == 0:
            return f"Pedestrian {self.selected}: no examples at this step."
        rows = "\n".join(f"| {r + 1} | {'-' if not np.isfinite(s) else f'{s:.3f}'} |"
                         for r, s in zip(ex.rank, ex.similarity))
        return f"Pedestrian {self.selected}: {len(ex)} examples\n\n| rank | similarity |\n|---|---|\n{rows}"

    def _positions_of(self, frame: Frame, ids: np.ndarray, fallback: np.ndarray) -> np.ndarray:
        out = np.array(fallback, dtype=float)
        _, ia, ib = np.intersect1d(ids, frame.ids, return_indices=True)
        out[ia] = frame.positions[ib]
        return out

    def _colors_of(self, frame: Frame, ids: np.ndarray) -> np.ndarray:
        out = np.full((len(ids), 3), 120, np.uint8)
        _, ia, ib = np.intersect1d(ids, frame.ids, return_indices=True)
        out[ia] = self.pedestrian_colors(frame)[ib]
        return out


def prediction_segments(modes: np.ndarray, now: np.ndarray, base: np.ndarray, selected: np.ndarray, *,
                        all_modes: bool = False, max_modes: int = K_MODES,
                        height: float = 0.08) -> tuple[np.ndarray, np.ndarray]:
    """Line segments ``(L, 2, 3)`` and their colours ``(L, 2, 3)`` uint8 of the predicted futures.

    modes ``(P, K, T, 2)``, now ``(P, 2)`` (where each line starts), base ``(P, 3)`` colours,
    selected ``(P,)`` bool (the picked pedestrian: all K modes in orange). Every other pedestrian:
    its most likely mode (:func:`mode_likelihoods`), or with ``all_modes`` the first ``max_modes``;
    lines fade along the horizon and, where several modes are drawn, with lower likelihood.
    """
    P, K, T, _ = modes.shape
    like = mode_likelihoods(modes) if K > 1 else np.ones((P, 1))
    best = np.argmax(like, axis=1)
    along = np.linspace(0.15, 0.9, T)
    fade_t = np.stack([along, along + 0.75 / max(T, 1)], -1)  # (T, 2)
    segs, cols = [], []
    for i in range(P):
        if selected[i]:
            ks, rgb = np.arange(K), np.array((255, 170, 0), float)
        elif all_modes:
            ks, rgb = np.arange(min(max_modes, K)), base[i].astype(float)
        else:
            ks, rgb = best[i:i + 1], base[i].astype(float)
        if len(ks) == 0:
            continue
        path = np.concatenate([np.broadcast_to(now[i], (len(ks), 1, 2)), modes[i, ks]], axis=1)  # (k, T+1, 2)
        seg = np.zeros((len(ks), T, 2, 3), np.float32)
        seg[..., 0, :2], seg[..., 1, :2] = path[:, :-1], path[:, 1:]
        seg[..., 2] = height
        rel = like[i, ks] / like[i, ks].max()  # 1 for the most likely drawn mode
        amount = fade_t[None] + (0.0 if len(ks) == 1 else 0.6 * (1.0 - rel)[:, None, None])
        cols.append(meshes.fade(np.broadcast_to(rgb, (len(ks), T, 2, 3)), amount).reshape(-1, 2, 3))
        segs.append(seg.reshape(-1, 2, 3))
    if not segs:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    return np.concatenate(segs), np.concatenate(cols)


def pick_pedestrian(origin: np.ndarray, direction: np.ndarray, positions: np.ndarray, radii: np.ndarray,
                    height: float) -> int | None:
    """Index of the first upright cylinder (base ``positions`` ``(N, 2)`` [m], ``radii`` ``(N,)``,
    ``height`` [m]) that the ray ``origin + t * direction`` (3-vectors) passes through, else None."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    o = np.asarray(origin, float)
    r = np.asarray(radii, float) + 0.1  # a little slack: people are thin on screen
    rel = o[:2] - positions  # (N, 2)
    hit_t = np.full(len(positions), np.inf)
    a = float(d[:2] @ d[:2])
    if a > 1e-12:  # entering the side wall
        b = 2 * rel @ d[:2]
        c = (rel * rel).sum(1) - r * r
        disc = b * b - 4 * a * c
        t = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a)
        z = o[2] + t * d[2]
        ok = (disc >= 0) & (t >= 0) & (z >= 0) & (z <= height)
        hit_t[ok] = t[ok]
    if abs(d[2]) > 1e-12:  # through the top cap
        t = (height - o[2]) / d[2]
        if t >= 0:
            xy = o[:2] + t * d[:2]
            ok = np.linalg.norm(xy - positions, axis=1) <= r
            hit_t[ok] = np.minimum(hit_t[ok], t)
    if not np.isfinite(hit_t).any():
        return None
    return int(np.argmin(hit_t))


def metrics_markdown(frame: Frame, outcome: str | None = None) -> str:
    """The metrics panel: step, time, counts, robot speed and every per-step metric, as a markdown table."""
    rows = [("step", str(frame.step)), ("time [s]", f"{frame.time:.1f}"), ("pedestrians", str(len(frame.ids)))]
    if frame.predictions is not None:
        rows.append(("predicted", str(len(frame.predictions.ids))))
    if frame.robot_velocity is not None:
        rows.append(("robot speed [m/s]", f"{np.linalg.norm(frame.robot_velocity):.2f}"))
    for name, value in frame.metrics.items():
        rows.append((name, "-" if not np.isfinite(value) else f"{value:.3f}"))
    if outcome:
        rows.append(("outcome", outcome))
    return "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)
