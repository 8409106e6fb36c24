"""`wvn navigate`: the closed loop in the simulator (docs/navigation.md).

Phase 1, teach (the `learned` baseline only): the operator's demonstration is simulated as
`wvn sim` writes it and learned on by the replay, the learner's own code path, into a
model. Phase 2, autonomous: from the start of the demonstration, the robot drives to a
sequence of goals. At `navigation.frame_rate` the cameras are rendered, each pixel gets
a traversability and a confidence from the baseline's source, and the mapper fuses them;
at `navigation.replan_rate` the planner plans on the mapper's map; the follower's command
moves the robot with the demonstration's kinematics (`sim.advance`: the terrain's traction
scales the achieved velocity) at 50 Hz. A step that would put the footprint into an
obstacle is not taken and counts as a collision (contacts less than 1 s apart count once);
the robot then backs off 0.3 m where it can (a bumper's reflex) and plans again.
Observers (`observers:`, `--rerun`) watch the closed loop: `on_run_started`, one
`on_navigation_step` per step (with each camera's image, traversability and confidence) and
`on_run_finished`; the teach phase's replay runs without the `Observer` classes.

The baselines differ only in the per-pixel source: `oracle` (the ground truth: traction
of the ground, 0 on obstacles), `geometry` (obstacles 0, all ground 1: mud looks like
ground, as to an elevation map) and `learned` (the model's traversability on the ground,
rescaled so its threshold is 0.5 and never below 0.1, with its confidence; obstacles as
geometry knows them). A failing mapper (a camera without intrinsics), planner or follower is
named like every plugin failure; the robot stops and the run goes on to the next goal. Each finished goal is saved, so
Ctrl-C stops cleanly and `--resume` continues with the goal that was interrupted.
"""

from __future__ import annotations

import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from ..config import Config, ObserverConfig, validate
from ..core.errors import InputError, PluginError, WvnError
from ..core.files import METRICS
from ..core.grid import GridMap
from ..core.types import NavigationStepEvent, Prediction, RunStartedEvent, RunSummary
from ..data import sim
from ..data.worlds import family
from ..plugin.boundary import check_command, check_grid, check_path, guarded, plugin_label
from ..plugin.registry import get_registry
from ..report import navigation as pictures
from .run import StopSignals, claim_folder, release_folder

if TYPE_CHECKING:
    from ..core.model import TraversabilityModel
    from ..learning.learner import Learner
    from ..pipeline.build import Pipeline
    from ..plugin.observers import Observers

BASELINES = ("learned", "geometry", "oracle")
RATE = 50.0  # Hz of the robot's kinematics
INVOCATION, STATE = "navigate.json", "state.npz"
MARKERS = (INVOCATION, METRICS)
FOOTPRINT = np.array([(fx, fy) for fx in (-0.4, 0.0, 0.4) for fy in (-0.2, 0.0, 0.2)])  # sim.ROBOT's outline, base frame
CLEARANCE = 0.5  # m: a goal closer than this to an obstacle is refused
BACK_OFF = 0.3  # m the robot backs off after touching an obstacle
CONTACT_GAP = 1.0  # s: contacts less than this apart are one collision


@dataclass
class Scene:
    """The world with its ground truth as grids, and the checks of goals against it."""

    world: sim.World
    classes: np.ndarray
    obstacle: np.ndarray
    low_traction: tuple[int, ...]

    @classmethod
    def make(cls, world: str, seed: int, length: float) -> Scene:
        w = sim.make_world(seed, length, world)
        classes, obstacle = sim.truth_grid(w)
        return cls(w, classes, obstacle, family(world).low_traction)

    def cell(self, xy) -> tuple[np.ndarray, np.ndarray]:
        xy = np.asarray(xy, float).reshape(-1, 2)
        c, r = np.rint((xy - self.world.origin) / sim.GRID).astype(int).T
        H, W = self.classes.shape
        return np.clip(r, 0, H - 1), np.clip(c, 0, W - 1)

    def bounds(self) -> tuple[float, float, float, float]:
        H, W = self.classes.shape
        (x0, y0), margin = self.world.origin, 1.0
        return x0 + margin, x0 + (W - 1) * sim.GRID - margin, y0 + margin, y0 + (H - 1) * sim.GRID - margin

    def blocked(self, x: float, y: float, yaw: float) -> bool:
        c, s = math.cos(yaw), math.sin(yaw)
        points = np.column_stack([x + FOOTPRINT[:, 0] * c - FOOTPRINT[:, 1] * s, y + FOOTPRINT[:, 0] * s + FOOTPRINT[:, 1] * c])
        return bool(self.obstacle[self.cell(points)].any())

    def near_obstacle(self, xy, clearance: float) -> bool:
        r, c = self.cell(xy)
        k = int(math.ceil(clearance / sim.GRID))
        return bool(self.obstacle[max(0, r[0] - k):r[0] + k + 1, max(0, c[0] - k):c[0] + k + 1].any())

    def check_goal(self, goal, what: str) -> None:
        x0, x1, y0, y1 = self.bounds()
        x, y = goal
        if not (x0 <= x <= x1 and y0 <= y <= y1):
            raise InputError(f"{what} = {x:g},{y:g}: outside the world, which spans x {x0:.1f} to {x1:.1f} and "
                             f"y {y0:.1f} to {y1:.1f} m; give a goal inside it")
        if self.near_obstacle(goal, CLEARANCE):
            r, c = self.cell(goal)
            names = sorted({sim.CLASS_NAMES[k] for k in np.unique(self.classes[max(0, r[0] - 5):r[0] + 6, max(0, c[0] - 5):c[0] + 6])
                            if k in family(self.world.family).obstacles})
            raise InputError(f"{what} = {x:g},{y:g}: inside an obstacle or within {CLEARANCE} m of one "
                             f"({', '.join(names)}); give a goal on open ground")

    def mud_on_line(self, a, b) -> int:
        n = max(2, int(np.hypot(*np.subtract(b, a)) / sim.GRID))
        points = np.linspace(a, b, n)
        return int(np.isin(self.classes[self.cell(points)], self.low_traction).sum())

    def truth_traversability(self) -> np.ndarray:
        table = np.nan_to_num(sim.traction_table(self.world.family), nan=0.0)
        trav = np.clip(table[self.classes], 0.0, 1.0)
        trav[self.obstacle] = 0.0
        return trav


def make_goals(scene: Scene, start: tuple[float, float], count: int, seed: int) -> list[tuple[float, float]]:
    """`count` goals 10-30 m apart, each on open ground; every other one is chosen so that the straight line to
    it crosses low-traction ground, where such a goal exists."""
    rng = np.random.default_rng([seed, 17])
    x0, x1, y0, y1 = scene.bounds()
    goals, here = [], start
    for k in range(count):
        candidates = []
        for _ in range(400):
            d, a = rng.uniform(10.0, 30.0), rng.uniform(-math.pi, math.pi)
            g = (here[0] + d * math.cos(a), here[1] + d * math.sin(a))
            if x0 + 2 <= g[0] <= x1 - 2 and y0 + 2 <= g[1] <= y1 - 2 and not scene.near_obstacle(g, 1.0):
                candidates.append(g)
        if not candidates:
            raise InputError(f"no open ground 10-30 m from {here[0]:.1f},{here[1]:.1f} in this world for goal {k}")
        if k % 2 == 0:
            crossing = [g for g in candidates if scene.mud_on_line(here, g) > 5]
            candidates = crossing or candidates
        g = candidates[0]
        goals.append((round(float(g[0]), 2), round(float(g[1]), 2)))
        here = g
    return goals


def calibrated(trav: np.ndarray, threshold: float) -> np.ndarray:
    """The learned traversability on a scale where the model's threshold is 0.5; at least 0.1, so the learned
    score alone never makes a cell an obstacle (that is geometry's)."""
    thr = min(max(threshold, 1e-3), 1 - 1e-3)
    low = 0.1 + 0.4 * trav / thr
    high = 0.5 + 0.5 * (trav - thr) / (1 - thr)
    return np.where(trav < thr, low, high).astype(np.float32)


@dataclass
class Outcome:
    goal: tuple[float, float]
    status: str = "running"  # reached, timeout, unreachable, plugin_error, interrupted
    time_s: float = 0.0
    path_length_m: float = 0.0
    mud_s: float = 0.0
    collisions: int = 0
    straight_m: float = 0.0
    message: str = ""
    trajectory: list = field(default_factory=list)


class Navigation:
    """One closed-loop run: a world, a seed, a baseline and its goals (docs/navigation.md)."""

    def __init__(self, config: Config, out: str | Path, *, world: str = "park", seed: int = 0, baseline: str = "learned",
                 goals: list[tuple[float, float]] | None = None, count: int = 4, teach: float = 60.0,
                 size: tuple[int, int] = (320, 240), progress: bool = True, overwrite: bool = False,
                 resumed: bool = False):
        if baseline not in BASELINES:
            raise InputError(f"baseline = {baseline!r} (--baseline): expected one of {', '.join(BASELINES)}")
        if not (teach > 0 and count >= 1):
            raise InputError(f"--teach {teach}, --goals {count}: expected seconds > 0 and at least one goal")
        self.config, self.world_name, self.seed, self.baseline = config, world, seed, baseline
        self.teach_s, self.size, self.progress = teach, size, progress
        self.out = Path(out)
        self.scene = Scene.make(world, seed, teach)  # the world `wvn sim` makes for a demonstration this long
        route = self.scene.world.route
        self.start = (float(route[0, 0]), float(route[0, 1]), float(route[0, 2]))
        if goals:
            for k, g in enumerate(goals):
                self.scene.check_goal(g, f"--goal {k + 1}")
        self.goals = list(goals) if goals else make_goals(self.scene, self.start[:2], count, seed)
        self.created = None if resumed else claim_folder(self.out, overwrite=overwrite, markers=MARKERS)
        self.outcomes: list[Outcome] = []
        self.timings: dict[str, list[float]] = {"mapping": [], "planning": [], "following": [], "loop": [],
                                                "render": [], "perception": []}
        self.teach_summary: dict = {}
        self.pose = self.start
        registry = get_registry()
        from ..pipeline.build import build_observers, construct  # the same construction, and failure naming, as a run's

        self.resumed = resumed
        self.observer_errors: list[str] = []
        try:
            self.mapper = construct(registry.get("mapper", config.mapper.name), config, _cpu())
            self.planner = construct(registry.get("planner", config.planner.name), config, _cpu())
            self.follower = construct(registry.get("follower", config.follower.name), config, _cpu())
            self.observers: Observers = build_observers(config, registry)
        except BaseException:
            release_folder(self.out, self.created)
            raise
        self.labels = {slot: plugin_label(slot, getattr(self, slot)) for slot in ("mapper", "planner", "follower")}
        self.cameras = [sim.front_camera(*size)]
        self.pipeline: Pipeline | None = None
        self.model: TraversabilityModel | None = None
        self.learner: Learner | None = None  # learning online (navigation.learn_online)
        self.learn_t0, self.steps_at_start = 0.0, 0

    # --- phase 1 -------------------------------------------------------------------------

    def teach(self) -> None:
        """The demonstration and the learner on it: `wvn sim` then `wvn run`'s replay, into out/teach/."""
        from ..learning.model_file import load_model
        from ..pipeline.build import build_pipeline
        from .replay import run_replay

        folder = self.out / "teach"
        model_file = folder / "run" / "model.pt"
        if not model_file.is_file():
            started = time.monotonic()
            recording = sim.simulate(folder / "recording", world=self.world_name, seed=self.seed, duration=self.teach_s,
                                     size=self.size, heldout=0, progress=self.progress)
            # the closed loop's observers watch the closed loop: the teach replay runs without the Observer classes
            quiet = {name: ObserverConfig(enabled=False) for name in get_registry().plugins["observer"]}
            config = self.config.model_copy(update={"observers": {**self.config.observers, **quiet}})
            metrics = run_replay(config, recording, folder / "run", progress=self.progress, overwrite=True)
            self.teach_summary = {"seconds": self.teach_s, "wall_s": time.monotonic() - started,
                                  "training_steps": metrics["training"]["steps"], "threshold": metrics["threshold"]}
        _, model, _ = load_model(model_file)
        pipeline = self.pipeline = build_pipeline(self.config)
        pipeline.check_feature_size(model.dim, f"model '{model_file}'")
        self.model = model.to(pipeline.device)
        if self.config.navigation.learn_online:
            self.continue_learning(folder)

    def continue_learning(self, folder: Path) -> None:
        """The teach replay's learner from its checkpoint, to go on learning while driving: its stream time goes on
        1 s after the demonstration's last state."""
        from ..core import checkpoint
        from ..core.files import CHECKPOINT
        from ..data.recording import Recording
        from ..learning.learner import Learner

        assert self.pipeline is not None
        recording = Recording(folder / "recording", lenient=True)
        self.learner = Learner(self.config, recording.robot, recording.cameras, self.pipeline.backbone.dim,
                               self.pipeline.new_score(), self.pipeline.device)
        self.learner.load_state_dict(checkpoint.load(folder / "run" / CHECKPOINT, "wvn-mission")["learner"])
        self.learn_t0 = (self.learner.last_state_t or 0.0) + 1.0 - self.mission_t
        self.steps_at_start = self.learner.trainer.steps

    def learn_state(self, t: float, x: float, y: float, yaw: float, v: tuple[float, float], cmd: float) -> None:
        """One kinematics step for the online learner (its traction score), when it learns online."""
        if self.learner is not None:
            from ..core.types import RobotState

            self.learner.add_state(RobotState(t=self.learn_t0 + t, T_world_base=sim.base_pose(x, y, yaw), v=v,
                                              cmd=(cmd, 0.0)))

    # --- phase 2 -------------------------------------------------------------------------

    def perceive(self, camera, image: np.ndarray, classes: np.ndarray, t: float = 0.0,
                 pose=None) -> tuple[np.ndarray, np.ndarray]:
        """Per-pixel traversability and confidence from this run's baseline; learning online, the frame goes to the
        learner (time `t` of the mission, base `pose`) and the steps due are trained before the model predicts."""
        fam = family(self.world_name)
        obstacle = np.isin(classes, fam.obstacles)
        sky = classes == sim.SKY
        if self.baseline == "oracle":
            table = np.nan_to_num(sim.traction_table(self.world_name), nan=1.0)
            trav = np.clip(table[classes], 0, 1).astype(np.float32)
            conf = np.ones_like(trav)
        elif self.baseline == "geometry":
            trav, conf = np.ones(classes.shape, np.float32), np.ones(classes.shape, np.float32)
        else:
            assert self.pipeline is not None and self.model is not None
            extraction = self.pipeline.extractor(image, camera.name)
            if self.learner is not None and pose is not None:
                self.learner.add_frame(self.learn_t0 + t, camera.name, pose, extraction.image, extraction.segments)
                if self.learner.train_until(self.learn_t0 + t):
                    self.model.load_state_dict(self.learner.model.state_dict())
            prediction = self.pipeline.predict(self.model, extraction, image.shape[:2])
            trav = calibrated(prediction.traversability, float(self.model.threshold))
            conf = prediction.confidence.astype(np.float32)
        trav = np.where(obstacle, 0.0, trav).astype(np.float32)
        conf = np.where(obstacle, 1.0, np.where(sky, 0.0, conf)).astype(np.float32)
        return trav, conf

    def drive(self, index: int, signals: StopSignals) -> Outcome:
        """Drive to goal `index` from the current pose; the outcome, with its trajectory."""
        nav = self.config.navigation
        goal = self.goals[index]
        x, y, yaw = self.pose
        outcome = Outcome(goal=goal, straight_m=math.hypot(goal[0] - x, goal[1] - y))
        limit = 20.0 + 3.0 * outcome.straight_m / self.follower.params.max_speed if hasattr(
            self.follower.params, "max_speed") else 20.0 + 3.0 * outcome.straight_m
        rng = np.random.default_rng([self.seed, 23, index])
        frame_dt, steps = 1.0 / nav.frame_rate, max(1, int(round(RATE / nav.frame_rate)))
        t, traction, last_contact = 0.0, 1.0, -math.inf
        path: np.ndarray | None = None
        grid: GridMap | None = None
        next_plan, no_path_since = 0.0, None
        frames: list[tuple[float, np.ndarray, GridMap | None, tuple]] = []
        map_fn = guarded(self.labels["mapper"], self.mapper.map)
        update_fn = guarded(self.labels["mapper"], self.mapper.update)
        plan_fn = guarded(self.labels["planner"], self.planner.plan)
        follow_fn = guarded(self.labels["follower"], self.follower.command)
        outcome.trajectory.append((x, y))
        bar = tqdm(total=round(limit, 1), unit="s", desc=f"goal {index + 1}/{len(self.goals)}", leave=False,
                   disable=not self.progress, bar_format="{desc}: {n:.1f}/{total:.1f} s [{elapsed}{postfix}]")
        t_base = self.mission_t
        try:
            while True:
                if signals.requested:
                    outcome.status = "interrupted"
                    break
                if math.hypot(goal[0] - x, goal[1] - y) <= nav.goal_tolerance:
                    outcome.status = "reached"
                    break
                if t >= limit:
                    outcome.status = "timeout"
                    break
                now = t_base + t
                pose = sim.base_pose(x, y, yaw)
                loop_ms = 0.0
                images, predictions = {}, {}  # what the cameras saw this step, for the observers
                for camera in self.cameras:
                    begun = time.perf_counter()
                    image, _, classes, depth = sim.render(self.scene.world, camera, pose @ camera.T_base_camera,
                                                          rng, now, with_depth=True)
                    self.timings["render"].append((time.perf_counter() - begun) * 1000)
                    begun = time.perf_counter()
                    trav, conf = self.perceive(camera, image, classes, now, pose)
                    self.timings["perception"].append((time.perf_counter() - begun) * 1000)
                    images[camera.name], predictions[camera.name] = image, Prediction(trav, conf)
                    begun = time.perf_counter()
                    update_fn(now, pose, camera, trav, conf, depth)
                    ms = (time.perf_counter() - begun) * 1000
                    self.timings["mapping"].append(ms)
                    loop_ms += ms
                    if len(frames) == 0 or now - frames[-1][0] >= 2.0:
                        frames.append((now, image, grid, (x, y, yaw)))
                try:
                    replanned = t >= next_plan
                    if replanned:
                        begun = time.perf_counter()
                        grid = check_grid(self.labels["mapper"], map_fn(now, (x, y, yaw)))
                        path = check_path(self.labels["planner"], plan_fn(grid, (x, y, yaw), goal))
                        ms = (time.perf_counter() - begun) * 1000
                        self.timings["planning"].append(ms)
                        loop_ms += ms
                        next_plan = t + 1.0 / nav.replan_rate
                        if path is None:
                            no_path_since = t if no_path_since is None else no_path_since
                            if t - no_path_since >= nav.give_up_after:
                                outcome.status = "unreachable"
                                outcome.message = (f"{self.labels['planner']} found no path to {goal[0]:g},{goal[1]:g} "
                                                   f"for {nav.give_up_after:g} s")
                                break
                        else:
                            no_path_since = None
                    begun = time.perf_counter()
                    assert grid is not None
                    cmd = (0.0, 0.0) if path is None else check_command(self.labels["follower"],
                                                                        follow_fn(grid, (x, y, yaw), path))
                    ms = (time.perf_counter() - begun) * 1000
                    self.timings["following"].append(ms)
                    self.timings["loop"].append(loop_ms + ms)
                    self.observed("on_navigation_step", event=NavigationStepEvent(
                        t=now, goal_index=index, goal=goal, pose=(x, y, yaw), grid=grid, path=path,
                        command=(float(cmd[0]), float(cmd[1])), replanned=replanned, images=images,
                        predictions=predictions))
                except PluginError as exc:  # the robot stops; the run goes on with the next goal
                    outcome.status, outcome.message = "plugin_error", str(exc)
                    break
                for k in range(steps):
                    nx, ny, nyaw, traction, vx, vy, _ = sim.advance(self.scene.world, x, y, yaw, traction, cmd[0], cmd[1],
                                                                   1.0 / RATE, rng)
                    if self.scene.blocked(nx, ny, nyaw):  # the step is not taken: the bumper's reflex backs off
                        now_s = t + k / RATE
                        outcome.collisions += 1 if now_s - last_contact > CONTACT_GAP else 0
                        last_contact, traction, next_plan = now_s, 0.0, t + frame_dt  # and a new plan at once
                        bx, by = x - BACK_OFF * math.cos(yaw), y - BACK_OFF * math.sin(yaw)
                        if not self.scene.blocked(bx, by, yaw):
                            outcome.path_length_m += BACK_OFF
                            x, y = bx, by
                        break
                    outcome.path_length_m += math.hypot(nx - x, ny - y)
                    x, y, yaw = nx, ny, nyaw
                    self.learn_state(t_base + t + (k + 1) / RATE, x, y, yaw, (vx, vy), cmd[0])
                    if self.scene.classes[self.scene.cell((x, y))][0] in self.scene.low_traction:
                        outcome.mud_s += 1.0 / RATE
                t += frame_dt
                outcome.trajectory.append((x, y))
                bar.n = round(min(t, limit), 1)
                bar.set_postfix_str(f"{math.hypot(goal[0] - x, goal[1] - y):.1f} m to go, {outcome.collisions} "
                                    "collisions", refresh=False)
                bar.refresh() if len(outcome.trajectory) % 20 == 0 else None
        except PluginError as exc:  # the mapper failed (a camera without intrinsics): the robot stops, on to the next goal
            outcome.status, outcome.message = "plugin_error", str(exc)
        finally:
            bar.close()
        outcome.time_s = t
        self.mission_t = t_base + t
        self.pose = (x, y, yaw)
        last_grid = grid
        if last_grid is None or outcome.status in ("reached", "timeout", "unreachable"):
            try:
                last_grid = check_grid(self.labels["mapper"], map_fn(self.mission_t, self.pose))
            except PluginError:
                pass
        if outcome.status != "interrupted":
            pictures.goal_figure(self.out / f"goal_{index + 1:02d}.png", self.scene.world.origin, sim.GRID,
                                 self.scene.truth_traversability(), self.scene.obstacle, last_grid, outcome.trajectory,
                                 path, self.goals[index], title=f"{self.baseline}, goal {index + 1}: {outcome.status}")
            pictures.frame_strip(self.out / f"frames_goal_{index + 1:02d}.png", frames, goal)
        return outcome

    mission_t = 0.0

    def run(self) -> dict:
        interrupted = False
        try:
            if self.baseline == "learned":
                self.teach()
            self.observed("on_run_started", event=RunStartedEvent(
                out_dir=str(self.out), resumed=self.resumed, runtime="navigate", config=self.config.model_dump(),
                cameras={camera.name: camera for camera in self.cameras}, robot=sim.ROBOT, t_start=0.0))
            with StopSignals() as signals:
                for index in range(len(self.outcomes), len(self.goals)):
                    outcome = self.drive(index, signals)
                    if outcome.status == "interrupted":
                        interrupted = True
                        break
                    self.outcomes.append(outcome)
                    self.save_state()
        except KeyboardInterrupt:
            interrupted = True
        finally:
            if self.pipeline is not None:
                self.pipeline.close()
        metrics = self.metrics(interrupted)
        (self.out / METRICS).write_text(json.dumps(metrics, indent=1))
        self.observed("on_run_finished", summary=RunSummary(out_dir=str(self.out), metrics=metrics))
        return metrics

    def observed(self, hook: str, **event) -> None:
        """Tell the observers; one that raises is named once on stderr and counted (metrics' `observer_errors`)."""
        for problem in self.observers.notify(hook, **event):
            if not self.observer_errors:
                tqdm.write(f"warning: {problem} (the run goes on; later failures are only counted)", file=sys.stderr)
            self.observer_errors.append(problem)

    # --- outputs and resume ----------------------------------------------------------------

    def metrics(self, interrupted: bool) -> dict:
        done = self.outcomes
        stats = {k: _stats(v) for k, v in self.timings.items() if v}
        return {
            "world": self.world_name, "seed": self.seed, "baseline": self.baseline,
            "plugins": {slot: getattr(self.config, slot).model_dump() for slot in ("mapper", "planner", "follower")},
            "goals": [{k: v for k, v in o.__dict__.items() if k != "trajectory"} for o in done],
            "summary": {
                "goals": len(self.goals), "done": len(done),
                "reached": sum(o.status == "reached" for o in done),
                "success_rate": sum(o.status == "reached" for o in done) / len(done) if done else None,
                "mud_s": sum(o.mud_s for o in done), "collisions": sum(o.collisions for o in done),
                "path_length_m": sum(o.path_length_m for o in done), "time_s": sum(o.time_s for o in done),
            },
            "timings_ms": stats, "teach": self.teach_summary,
            "observer_errors": {"count": len(self.observer_errors), "first": self.observer_errors[:3]},
            "observer_outputs": self.observers.outputs(),
            "online_training_steps": None if self.learner is None else self.learner.trainer.steps - self.steps_at_start,
            "finished": len(done) == len(self.goals), "interrupted": interrupted,
        }

    def save_invocation(self) -> None:
        (self.out / INVOCATION).write_text(json.dumps({
            "config": self.config.model_dump(), "world": self.world_name, "seed": self.seed, "baseline": self.baseline,
            "goals": self.goals, "teach": self.teach_s, "size": list(self.size)}, indent=1))

    def save_state(self) -> None:
        mapper = {f"mapper.{k}": np.asarray(v if v is not None else np.nan) for k, v in self.mapper.state_dict().items()}
        outcomes = json.dumps([o.__dict__ for o in self.outcomes])
        tmp = self.out / "state.tmp.npz"
        arrays = {"pose": np.array(self.pose), "mission_t": np.array(self.mission_t), "outcomes": np.array(outcomes),
                  "timings": np.array(json.dumps(self.timings)), "teach": np.array(json.dumps(self.teach_summary)), **mapper}
        np.savez(tmp, **arrays)  # type: ignore[arg-type]  # numpy types **kwds as its allow_pickle flag
        tmp.replace(self.out / STATE)

    @classmethod
    def resume(cls, out: str | Path, progress: bool = True) -> Navigation:
        out = Path(out)
        try:
            saved = json.loads((out / INVOCATION).read_text())
            config = validate(saved["config"], f"config saved in {out / INVOCATION}", get_registry())
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"--resume {out}: no navigation run to continue there ({exc}); start one with wvn navigate") from exc
        nav = cls(config, out, world=saved["world"], seed=saved["seed"], baseline=saved["baseline"],
                  goals=[tuple(g) for g in saved["goals"]], teach=saved["teach"], size=tuple(saved["size"]),
                  progress=progress, resumed=True)
        if (out / STATE).is_file():
            with np.load(out / STATE) as state:
                x, y, yaw = (float(v) for v in state["pose"])
                nav.pose = (x, y, yaw)
                nav.mission_t = float(state["mission_t"])
                nav.outcomes = [Outcome(**{**o, "goal": tuple(o["goal"])}) for o in json.loads(str(state["outcomes"]))]
                nav.timings.update(json.loads(str(state["timings"])))
                nav.teach_summary = json.loads(str(state["teach"]))
                mapper = {k.split(".", 1)[1]: state[k] for k in state.files if k.startswith("mapper.")}
                nav.mapper.load_state_dict({k: (None if v.shape == () and np.isnan(v) else v) for k, v in mapper.items()})
        if len(nav.outcomes) == len(nav.goals):
            raise InputError(f"--resume {out}: every goal of that run is done; start a new one with another --out")
        return nav


def navigate(config: Config, out, **kwargs) -> dict:
    nav = Navigation(config, out, **kwargs)
    nav.save_invocation()
    return nav.run()


def resume_navigation(out, progress: bool = True) -> dict:
    return Navigation.resume(out, progress).run()


def _stats(values: list[float]) -> dict:
    a = np.asarray(values)
    return {"mean": float(a.mean()), "p95": float(np.percentile(a, 95)), "max": float(a.max()), "n": int(len(a))}


def _cpu():
    import torch

    return torch.device("cpu")


__all__ = ["BASELINES", "Navigation", "WvnError", "calibrated", "make_goals", "navigate", "resume_navigation"]
