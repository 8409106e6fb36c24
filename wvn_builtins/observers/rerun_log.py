"""The `rerun` observer: a whole run in one Rerun recording (https://rerun.io), time-synchronised.

Needs the optional extra: ``pip install 'wvn-plugins[viz]'`` (rerun-sdk). Entity paths (docs/outputs.md,
"Rerun"), all on the timeline ``recording`` (seconds since the recording's first stamp):

- ``world``: the world frame, z up; ``world/path``: the base's path; ``world/robot``: the base pose
- ``world/robot/<camera>``: the camera's mounting and pinhole (its frustum in 3D), with ``image``,
  ``traversability`` (red below the threshold, blue above, the overlays' colours) and ``confidence``
  (viridis) at the camera's own resolution
- ``cameras/<camera>/segments``: the segment map at the backbone's image size
- ``world/footprints/<n>``: the footprints of second n, coloured by their tau (red 0, blue 1)
- ``world/mission/nodes``: the mission graph's nodes, coloured by the mean label painted into them
  (grey: none yet)
- ``curves/loss/{total,trav,reco}``, ``curves/threshold`` (also on the timeline ``step``),
  ``curves/auroc``, ``curves/accuracy``, ``timings/<stage>`` (ms per frame)

`wvn navigate` (``on_navigation_step``, on ``recording``: seconds of the closed loop): ``world/robot`` and
``world/path`` as above, ``world/robot/<camera>/{image,traversability,confidence}`` as above from each step's
rendered images and the baseline's values (coloured around 0.5, as the map), ``world/map`` (the map of each plan
as a textured patch on the ground: the traversability in the overlays' colours around 0.5, unknown cells grey),
``world/plan`` (the planned path), ``world/goal`` and ``curves/command/{forward,turn}``.
"""

from __future__ import annotations

import math
import uuid
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib import colormaps
from pydantic import Field

from wvn_plugins import (FrameEvent, GridMap, MissionEvent, NavigationStepEvent, Observer, Params, PluginError,
                         Prediction, RunStartedEvent, RunSummary, TrainingStepEvent, colorize, hookimpl)

INSTALL = "pip install 'wvn-plugins[viz]'"
PATH_STEP = 0.05  # m: the base's path keeps a point each time the base moved this far
GREY = (150, 150, 150)
MAP_Z, PLAN_Z = 0.01, 0.05  # m above the ground: the map just over it, the plan over the map
# colours by lookup of 256 levels: a colour map over every pixel costs ~10 ms a frame, a lookup ~1 ms
LEVELS = np.linspace(0.0, 1.0, 256, dtype=np.float32)
VIRIDIS = (colormaps["viridis"](LEVELS)[:, :3] * 255).astype(np.uint8)


def _levels(values: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(values, 0.0, 1.0) * 255).astype(np.uint8)


def _import_rerun():
    try:
        import rerun
    except ImportError as exc:
        raise PluginError(f"observer 'rerun' needs rerun-sdk, which is not installed here ({exc}); install the "
                          f"extra: {INSTALL}") from None
    return rerun


class RerunObserver(Observer):
    """The run as a Rerun recording: images, predictions, robot, footprints, mission graph, curves."""

    name = "rerun"

    class Params(Params):
        path: str = Field("run.rrd", description="the .rrd file to write, relative to the run's output folder")
        connect: str | None = Field(
            None, description="stream to a running Rerun viewer at this URL (rerun+http://HOST:9876/proxy) "
            "instead of writing path")
        image_every: int = Field(1, ge=1, description="log the images of every n-th processed frame of a camera")
        jpeg_quality: int = Field(85, ge=1, le=100, description="JPEG quality of the logged camera images")
        map_every: int = Field(1, ge=1, description="wvn navigate: log the map of every n-th plan (a map is "
                               "logged uncompressed, 3 bytes a cell)")

    def __init__(self, params=None, context=None):
        super().__init__(params, context)
        self.rr = _import_rerun()  # at build time: a missing extra stops the run before it starts
        self.stream: Any = None
        self.t0: float | None = None
        self.frames: dict[str, int] = {}
        self.path: list[np.ndarray] = []
        self.second = 0
        self.written: Path | None = None  # the file this run writes (None: streamed)
        self._trav_lut, self._lut_threshold = VIRIDIS, math.nan
        self._map_lut = colorize(LEVELS[None, :], 0.5)[0]  # a navigation map's traversability is on this scale
        self.goal_index: int | None = None
        self.plans = 0

    # --- the hooks ---------------------------------------------------------------------------

    def on_run_started(self, event: RunStartedEvent) -> None:
        rr, params = self.rr, self.params
        out = Path(event.out_dir).resolve()
        # one recording id per output folder: a resumed run's file joins the first one's in the viewer
        stream = rr.RecordingStream("wvn-plugins", recording_id=str(uuid.uuid5(uuid.NAMESPACE_URL, out.as_uri())))
        layout = blueprint(list(event.cameras), event.runtime)
        if params.connect:
            stream.connect_grpc(params.connect, default_blueprint=layout)
        else:
            self.written = _new_file(out / params.path if not Path(params.path).is_absolute() else Path(params.path),
                                     event.resumed)
            self.written.parent.mkdir(parents=True, exist_ok=True)
            stream.save(self.written, default_blueprint=layout)
        self.stream, self.t0 = stream, event.t_start
        stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for name, camera in event.cameras.items():
            stream.log(f"world/robot/{name}", rr.Transform3D(translation=camera.T_base_camera.matrix[:3, 3],
                                                             mat3x3=camera.T_base_camera.matrix[:3, :3]), static=True)
            stream.log(f"world/robot/{name}", rr.Pinhole(image_from_camera=np.asarray(camera.K),
                                                         resolution=[camera.width, camera.height],
                                                         camera_xyz=rr.ViewCoordinates.RDF), static=True)
        for key, colour in (("total", (20, 20, 20)), ("trav", (31, 119, 180)), ("reco", (255, 127, 14))):
            stream.log(f"curves/loss/{key}", rr.SeriesLines(colors=[colour], names=[key]), static=True)

    def on_frame_processed(self, event: FrameEvent) -> None:
        rr, stream, frame = self.rr, self.stream, event.frame
        if stream is None:
            return
        self._time(frame.t)
        if frame.T_world_base is not None:
            matrix = frame.T_world_base.matrix
            stream.log("world/robot", rr.Transform3D(translation=matrix[:3, 3], mat3x3=matrix[:3, :3]))
            if not self.path or np.linalg.norm(matrix[:3, 3] - self.path[-1]) >= PATH_STEP:
                self.path.append(matrix[:3, 3].copy())
        for stage, ms in event.timings_ms.items():
            stream.log(f"timings/{stage}", rr.Scalars(float(ms)))
        for key, value in (event.scores or {}).items():
            if value is not None and math.isfinite(value):
                stream.log(f"curves/{key}", rr.Scalars(float(value)))
        threshold = 0.5 if event.threshold is None else float(event.threshold)
        if threshold != self._lut_threshold:  # the colour map of this threshold, once per threshold
            self._trav_lut, self._lut_threshold = colorize(LEVELS[None, :], threshold)[0], threshold
        if self._images(frame.camera, frame.image, event.prediction, self._trav_lut) and event.segment_map is not None:
            stream.log(f"cameras/{frame.camera}/segments",
                       rr.SegmentationImage((event.segment_map + 1).astype(np.uint16)))  # -1 (no segment): 0

    def on_training_step(self, event: TrainingStepEvent) -> None:
        if self.stream is None:
            return
        self._time(event.t)
        self.stream.set_time("step", sequence=event.step)  # live: several steps can share one stream time
        for key, value in event.losses.items():
            if math.isfinite(value):
                self.stream.log(f"curves/loss/{key}", self.rr.Scalars(float(value)))
        self.stream.log("curves/threshold", self.rr.Scalars(float(event.threshold)))
        self.stream.reset_time()  # the frames that follow are on the recording's time line alone

    def on_mission_updated(self, event: MissionEvent) -> None:
        rr, stream = self.rr, self.stream
        if stream is None:
            return
        self._time(event.t)
        if len(self.path) >= 2:
            self._strip("world/path", np.array(self.path), (60, 60, 60))
        if len(event.footprints):
            quads = np.asarray(event.footprints, np.float32)
            colours = colorize(np.repeat(event.footprint_tau, 4)[None, :], 0.5)[0]
            triangles = (np.arange(len(quads))[:, None, None] * 4 + np.array([[0, 1, 2], [0, 2, 3]])).reshape(-1, 3)
            # each second's footprints are an entity of their own: the earlier ones stay in view
            stream.log(f"world/footprints/{self.second}", rr.Mesh3D(vertex_positions=quads.reshape(-1, 3),
                                                                   triangle_indices=triangles, vertex_colors=colours))
            self.second += 1
        if len(event.node_positions):
            labels = np.asarray(event.node_labels, np.float32)
            colours = np.where(np.isnan(labels)[:, None], np.array(GREY, np.uint8),
                               colorize(np.nan_to_num(labels)[None, :], 0.5)[0])
            stream.log("world/mission/nodes", rr.Points3D(event.node_positions, colors=colours, radii=0.04))

    def on_navigation_step(self, event: NavigationStepEvent) -> None:
        rr, stream = self.rr, self.stream
        if stream is None:
            return
        self._time(event.t)
        x, y, yaw = event.pose
        c, s = math.cos(yaw), math.sin(yaw)
        stream.log("world/robot", rr.Transform3D(translation=[x, y, 0.0], mat3x3=[[c, -s, 0], [s, c, 0], [0, 0, 1]]))
        if not self.path or math.hypot(x - self.path[-1][0], y - self.path[-1][1]) >= PATH_STEP:
            self.path.append(np.array([x, y, 0.0]))
        for camera, image in event.images.items():  # on the scale of the map: 0.5 is the threshold
            self._images(camera, image, event.predictions.get(camera), self._map_lut)
        stream.log("curves/command/forward", rr.Scalars(event.command[0]))
        stream.log("curves/command/turn", rr.Scalars(event.command[1]))
        if event.goal_index != self.goal_index:
            self.goal_index = event.goal_index
            stream.log("world/goal", rr.Points3D([[*event.goal, PLAN_Z]], colors=[(255, 200, 0)], radii=0.25,
                                                 labels=[f"goal {event.goal_index + 1}"]))
        if not event.replanned:
            return
        if len(self.path) >= 2:
            self._strip("world/path", np.array(self.path), (60, 60, 60))
        if event.grid is not None and self.plans % self.params.map_every == 0:
            self._map(event.grid)
        self.plans += 1
        if event.path is None:
            stream.log("world/plan", rr.Clear(recursive=False))  # no path now: the last one is no plan any more
        else:
            points = np.column_stack([event.path, np.full(len(event.path), PLAN_Z)])
            self._strip("world/plan", points, (255, 200, 0))

    def on_run_finished(self, summary: RunSummary) -> None:
        if self.stream is not None:
            self.stream.flush()
            self.stream.disconnect()
            self.stream = None

    def outputs(self) -> list[str]:
        return [str(self.written)] if self.written is not None else [self.params.connect] if self.params.connect else []

    # --- helpers --------------------------------------------------------------------------------

    def _images(self, camera: str, image: np.ndarray, prediction: Prediction | None, trav_lut: np.ndarray) -> bool:
        """A camera's image with its traversability (coloured by `trav_lut`) and confidence, if this is an
        `image_every`-th frame of the camera: whether it was logged."""
        n = self.frames.get(camera, 0)
        self.frames[camera] = n + 1
        if n % self.params.image_every:
            return False
        entity, quality = f"world/robot/{camera}", self.params.jpeg_quality
        self.stream.log(f"{entity}/image", self.rr.Image(image).compress(jpeg_quality=quality))
        if prediction is not None:
            for layer, values, lut in (("traversability", prediction.traversability, trav_lut),
                                       ("confidence", prediction.confidence, VIRIDIS)):
                self.stream.log(f"{entity}/{layer}", self.rr.Image(lut[_levels(values)]).compress(jpeg_quality=quality))
        return True

    def _map(self, grid: GridMap) -> None:
        """The grid as a texture on a patch of ground in the world frame: row 0 (the lowest y) at the texture's top
        (Rerun's uv origin), so each cell lies where it covers."""
        trav = grid.traversability
        texture = self._map_lut[_levels(np.nan_to_num(trav))]
        texture[np.isnan(trav)] = GREY
        x0, x1, y0, y1 = grid.extent()
        corners = [[x0, y0, MAP_Z], [x1, y0, MAP_Z], [x1, y1, MAP_Z], [x0, y1, MAP_Z]]
        self.stream.log("world/map", self.rr.Mesh3D(vertex_positions=corners, triangle_indices=[[0, 1, 2], [0, 2, 3]],
                                                    vertex_texcoords=[[0, 0], [1, 0], [1, 1], [0, 1]],
                                                    albedo_texture=texture))

    def _time(self, t: float) -> None:
        """The recording's own clock: seconds since its first stamp (live: since the first event seen)."""
        if self.t0 is None:
            self.t0 = t
        self.stream.set_time("recording", duration=max(0.0, t - self.t0))

    def _strip(self, entity: str, points: np.ndarray, colour: tuple[int, int, int]) -> None:
        self.stream.log(entity, self.rr.LineStrips3D([points], colors=[colour], radii=0.02))


def blueprint(cameras: list[str], runtime: str = "replay"):
    """The viewer's layout: the world in 3D above the curves, each camera's image and maps beside (the closed
    loop: the world above the commands, each camera's image, traversability and confidence beside)."""
    import rerun.blueprint as rrb

    def camera_views(name: str, segments: bool = True) -> list:
        base = f"world/robot/{name}"
        return [rrb.Spatial2DView(origin=base, contents=f"{base}/{layer}", name=f"{name} {layer}")
                for layer in ("image", "traversability", "confidence")] + \
            ([rrb.Spatial2DView(origin=f"cameras/{name}/segments", name=f"{name} segments")] if segments else [])

    if runtime == "navigate":  # no segment map: the closed loop's baselines give per-pixel values
        return rrb.Blueprint(
            rrb.Horizontal(rrb.Vertical(rrb.Spatial3DView(origin="world", name="world"),
                                        rrb.TimeSeriesView(origin="curves/command", name="command"), row_shares=[3, 1]),
                           rrb.Grid(*[view for name in cameras for view in camera_views(name, False)], grid_columns=1),
                           column_shares=[3, 1]),
            rrb.TimePanel(timeline="recording"), collapse_panels=True)
    curves = rrb.Horizontal(rrb.TimeSeriesView(origin="curves/loss", name="training loss"),
                            rrb.TimeSeriesView(origin="curves", contents=["curves/threshold", "curves/auroc",
                                                                          "curves/accuracy"], name="threshold, AUROC"),
                            rrb.TimeSeriesView(origin="timings", name="ms per frame"))
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(rrb.Spatial3DView(origin="world", name="world"), curves, row_shares=[3, 2]),
                       rrb.Grid(*[view for name in cameras for view in camera_views(name)], grid_columns=2),
                       column_shares=[3, 2]),
        rrb.TimePanel(timeline="recording"), collapse_panels=True)


def _new_file(path: Path, resumed: bool) -> Path:
    """`path`, or for a resumed run the first free `<stem>.resumed-N.rrd` beside it (the earlier file is kept)."""
    if not resumed or not path.exists():
        return path
    n = 1
    while (candidate := path.with_name(f"{path.stem}.resumed-{n}{path.suffix}")).exists():
        n += 1
    return candidate


@hookimpl
def register_observers(register):
    register(RerunObserver)
