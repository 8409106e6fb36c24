"""The ``wvn`` command line.

Each subcommand is a small function over the library; heavy modules (torch, the
plugins) are imported inside it so that ``wvn --help`` stays instant. An error the
user can fix (`WvnError`) is printed as one paragraph and exits with status 2;
``wvn --debug ...`` (or ``WVN_DEBUG=1``) shows the traceback instead.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from .core.errors import WvnError


def main(argv: list[str] | None = None, prog: str = "wvn") -> int:
    parser = build_parser(prog)
    args, extra = parser.parse_known_args(argv)
    if extra:  # only `wvn ros1` takes more: ROS remappings NAME:=VALUE (roslaunch appends __name:= and __log:=)
        if not (hasattr(args, "remap") and all(":=" in arg for arg in extra)):
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        args.remap = extra
    debug = args.debug or os.environ.get("WVN_DEBUG", "") not in ("", "0")
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return args.func(args) or 0
    except WvnError as exc:
        if debug:
            raise
        print(f"wvn: error: {exc}", file=sys.stderr)  # one paragraph; the terminal wraps it
        return 2
    except KeyboardInterrupt:
        print("wvn: interrupted", file=sys.stderr)
        return 130


class DefaultsFormatter(argparse.HelpFormatter):
    """Every option's help ends with its default, unless it has none (None, False, []) or says it already."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if action.default in (None, False, [], argparse.SUPPRESS) or "default" in text or "%(default)" in text:
            return text
        return f"{text} (default: %(default)s)"


class RawDefaultsFormatter(argparse.RawDescriptionHelpFormatter, DefaultsFormatter):
    """The description and epilog as written (line breaks kept), defaults shown."""


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose sub-commands show their defaults too (add_parser makes parsers of this class)."""

    def __init__(self, **kwargs) -> None:
        kwargs.setdefault("formatter_class", DefaultsFormatter)
        super().__init__(**kwargs)


def build_parser(prog: str = "wvn") -> argparse.ArgumentParser:
    from . import __version__

    parser = Parser(
        prog=prog,
        description="Online self-supervised visual traversability learning (Wild Visual Navigation) "
        "with pluggable backbones, segmenters, scores and inference modes. Docs: README.md and docs/.",
    )
    parser.add_argument("--version", action="version", version=f"wvn-plugins {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-paragraph errors")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")

    p = sub.add_parser("plugins", help="list every discovered plugin per slot, with its parameters",
                       description="List the plugins of every slot (backbone, subsampler, score, inference, mapper, planner, "
                       "follower) and the observers with "
                       "their distribution, version and parameters (type, default, help), then the name clashes, "
                       "the distributions that failed to load and those WVN_LOAD_PLUGINS left out.")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_plugins)

    p = sub.add_parser("presets", help="list the named pipelines of presets.yaml",
                       description="List the named pipelines of presets.yaml: the plugin of each slot and a "
                       "one-line description. A config names one with `extends:` (README, \"Presets\").")
    p.set_defaults(func=cmd_presets)

    config = sub.add_parser("config", help="inspect and validate configs",
                            description="Inspect and validate a config (a YAML file or a preset name) without "
                            "running anything.")
    config_sub = config.add_subparsers(title="config commands", metavar="ACTION", required=True)
    for name, func, text in (
        ("show", cmd_config_show, "print the fully resolved config (presets merged, defaults filled)"),
        ("check", cmd_config_check, "validate a config without building anything"),
    ):
        p = config_sub.add_parser(name, help=text, description=text)
        p.add_argument("config", help="a YAML file or a preset name")
        add_overrides(p)
        p.set_defaults(func=func)
        if name == "show":
            p.add_argument("--origin", action="store_true",
                           help="a preset's values, one a line, each with where it comes from (paper, release or this project)")
    p = sub.add_parser("run", help="replay a recording: learn online, write model.pt, metrics and pictures",
                       description="Replay a recording (docs/recordings.md) on a simulated clock: the pipeline "
                       "learns online as it would on the robot. Writes OUT/model.pt, metrics.json, "
                       "learning_curves.png, overlays/ and a resumable checkpoint.pt (docs/outputs.md).")
    p.add_argument("config", nargs="?", help="a YAML file or a preset name (not with --resume)")
    p.add_argument("--recording", help="the recording folder to replay")
    p.add_argument("--out", help="output folder: new or empty (created)")
    add_overwrite(p)
    p.add_argument("--resume", metavar="OUT", help="continue the run whose checkpoint is in OUT")
    p.add_argument("--stop-at", type=float, metavar="T",
                   help="stop T seconds after the recording's first stamp (resumable later)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_feature_cache(p)
    add_overrides(p)
    add_rerun(p)
    add_report(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("live", help="the live runtime (two processes) on a recording played in wall-clock time",
                       description="Play a recording in wall-clock time through the live runtime: a feature "
                       "process (extraction + inference) and a learning process exchanging features and "
                       "weights (docs/live.md). Writes OUT/model.pt, metrics.json and learning_curves.png; "
                       "Ctrl-C stops it cleanly (exit status 130).")
    p.add_argument("config", help="a YAML file or a preset name")
    p.add_argument("--recording", required=True, help="the recording folder to play")
    p.add_argument("--out", required=True, help="output folder: new or empty (created)")
    add_overwrite(p)
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (2 = twice real time)")
    p.add_argument("--duration", type=float, help="stop after this many wall-clock seconds")
    p.add_argument("--learner-threads", type=int, default=1, help="torch threads of the learning process")
    p.add_argument("--quiet", action="store_true", help="no progress line (one every 10 s on stderr)")
    add_overrides(p)
    add_rerun(p)
    add_report(p)
    p.set_defaults(func=cmd_live)

    p = sub.add_parser("ros1", help="the live runtime behind a ROS 1 node (needs ROS 1: make ros1)",
                       description="Subscribe to the cameras, odometry and commands the topics file names (the "
                       "one of `wvn convert`), learn online with the live runtime's two processes and publish "
                       "~<camera>/traversability, confidence, overlay and ~status (docs/ros.md). Writes "
                       "OUT/model.pt, metrics.json and learning_curves.png when it stops (Ctrl-C: status 130).")
    p.add_argument("config", help="a YAML file or a preset name")
    p.add_argument("--params", required=True, help="the topics YAML (docs/ros.md, docs/recordings.md)")
    p.add_argument("--out", required=True, help="output folder (created)")
    p.add_argument("--duration", type=float, help="stop after this many wall-clock seconds")
    p.add_argument("--learner-threads", type=int, default=1, help="torch threads of the learning process")
    p.set_defaults(remap=[])  # and any NAME:=VALUE arguments: ROS remappings, e.g. __name:=wvn_front
    add_overrides(p)
    p.set_defaults(func=cmd_ros1)

    p = sub.add_parser("predict", help="run a trained model on a folder of images",
                       description="Writes <stem>_trav.png and <stem>_conf.png per image (docs/outputs.md) "
                       "with the backbone, subsampler, inference mode and threshold saved in the model.")
    p.add_argument("--model", required=True, help="a model.pt written by `wvn run`")
    p.add_argument("--images", required=True, help="folder of PNG/JPEG images")
    p.add_argument("--out", required=True, help="output folder: new or empty (created)")
    add_overwrite(p, "an earlier prediction's")
    p.add_argument("--labels", help="folder of label PNGs with the same stems: also report AUROC and accuracy")
    p.add_argument("--overlays", action="store_true", help="also write <stem>_overlay.png pictures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_predict)

    recording = sub.add_parser("recording", help="inspect recordings",
                               description="Inspect recordings (the folder format: docs/recordings.md).")
    recording_sub = recording.add_subparsers(title="recording commands", metavar="ACTION", required=True)
    p = recording_sub.add_parser("check", help="validate a recording folder strictly and summarise it",
                                 description="Read a recording folder strictly (every row of states.csv and of "
                                 "each index.csv, every image header) and summarise it; the first problem is "
                                 "an error naming file and line.")
    p.add_argument("folder", help="a recording folder (docs/recordings.md)")
    p.set_defaults(func=cmd_recording_check)

    from .data.worlds import FAMILIES  # pure data: the renderer stays unloaded

    p = sub.add_parser("sim", help="write a simulated demonstration recording with ground-truth labels",
                       formatter_class=RawDefaultsFormatter,
                       description="Simulate an operator's demonstration drive through a world of one family and "
                       "write it as a recording\nwith a label image per frame and labelled held-out views "
                       "(docs/recordings.md).",
                       epilog="worlds:\n" + "\n".join(f"  {name:<8} {f.description}" for name, f in FAMILIES.items()))
    p.add_argument("out", help="new output folder (docs/recordings.md)")
    p.add_argument("--world", default="park", metavar="NAME",
                   help=f"world family: {', '.join(FAMILIES)} (default park; listed below)")
    p.add_argument("--seed", type=int, default=0, help="world layout, drive noise and sensor noise")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of demonstration")
    p.add_argument("--size", default="320x240", help="image WIDTHxHEIGHT")
    p.add_argument("--focal", metavar="FX[,FY]", help="focal lengths in pixels at --size (default 0.8 x width)")
    p.add_argument("--camera-height", type=float, default=0.6, metavar="M", help="camera above the ground, metres")
    p.add_argument("--pitch", type=float, default=20.0, metavar="DEG", help="camera pitch, degrees down from level")
    p.add_argument("--fps", type=float, default=10.0, help="camera frames per second")
    p.add_argument("--rate", type=float, default=50.0, help="states per second, a whole multiple of --fps")
    p.add_argument("--speed", type=float, default=1.0, help="commanded forward speed, m/s")
    p.add_argument("--rear-camera", nargs="?", const="infer", choices=["infer", "train"],
                   help="add a rear camera: inference only (the default) or also for training")
    p.add_argument("--heldout", type=int, default=24, help="labelled unseen views written to OUT/heldout/")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sim)
    p = sub.add_parser("navigate", help="the closed loop in the simulator: teach, then drive to goals (docs/navigation.md)",
                       description="Teach (the learned baseline: a simulated demonstration, learned on as wvn run "
                       "does), then drive autonomously to goals 10-30 m apart with the config's mapper, planner "
                       "and follower. Writes OUT/metrics.json (per-goal outcomes), goal_NN.png (the trajectory "
                       "over the ground truth and the robot's map) and frames_goal_NN.png (camera and map).")
    p.add_argument("config", nargs="?", help="a YAML file or a preset name (not with --resume)")
    p.add_argument("--world", default="park", metavar="NAME", help=f"world family: {', '.join(FAMILIES)}")
    p.add_argument("--seed", type=int, default=0, help="the world, the goals and the noise")
    p.add_argument("--out", help="output folder: new or empty (created)")
    p.add_argument("--baseline", default="learned", choices=["learned", "geometry", "oracle"],
                   help="where the map's traversability comes from (docs/navigation.md)")
    p.add_argument("--goals", type=int, default=4, help="number of goals to make (without --goal)")
    p.add_argument("--goal", action="append", default=[], metavar="X,Y",
                   help="a goal in world metres; repeat for several (instead of --goals)")
    p.add_argument("--teach", type=float, default=60.0, help="seconds of demonstration (also the world's size)")
    p.add_argument("--size", default="320x240", help="camera WIDTHxHEIGHT")
    add_overwrite(p)
    p.add_argument("--resume", metavar="OUT", help="continue the run in OUT with its first goal not done")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    add_overrides(p)
    add_rerun(p)
    p.set_defaults(func=cmd_navigate)
    p = sub.add_parser("demo", help="simulate a drive, learn on it with the offline preset, score unseen views",
                       description="The whole method in a minute or two, no download: wvn sim, wvn run offline "
                       "and wvn predict on held-out views; prints the numbers and where the pictures are.")
    p.add_argument("--out", default="demo-output", help="output folder; an earlier demo's is replaced")
    p.add_argument("--seed", type=int, default=0, help="the simulated world and drive")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of demonstration")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_demo)
    p = sub.add_parser("convert", help="convert a ROS 1 .bag or ROS 2 bag (sqlite3, MCAP) into a recording",
                       description="Convert a ROS 1 .bag or a ROS 2 bag (sqlite3 or MCAP) into a recording "
                       "folder, with the topics, frames and robot named in --topics (docs/recordings.md).")
    p.add_argument("bag", help="a .bag file or a ROS 2 bag folder")
    p.add_argument("out", help="new output folder")
    p.add_argument("--topics", required=True, help="YAML naming the topics, frames and robot (docs/recordings.md)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_convert)
    p = sub.add_parser("report", help="write OUT/report.html: one self-contained page of a run or a study",
                       description="Write FOLDER/report.html from a run's output folder (wvn run, wvn live) or a "
                       "study's: the summary table, learning curves, overlays over time, scores against labels and "
                       "the config (a study: its tables and loss curves). Pictures and style are inline: the page "
                       "fetches nothing and opens offline.")
    p.add_argument("folder", help="the --out of wvn run, wvn live or wvn study")
    p.add_argument("--heldout", metavar="DIR", help="also show the scores of `wvn predict --labels --out DIR`")
    p.set_defaults(func=cmd_report)
    p = sub.add_parser("study", help="run a grid of configs x seeds x recordings in parallel; tables and loss curves",
                       description="Run every cell of STUDY.yaml (docs/studies.md) not done yet, in worker processes, "
                       "and write OUT/study.csv, study.md, cells.csv and loss_curves.png.")
    p.add_argument("study", help="a STUDY.yaml")
    p.add_argument("--out", help="output folder (default: runs/<the STUDY.yaml's stem>)")
    p.add_argument("--workers", type=int, default=1, help="cells run at the same time (default 1)")
    p.add_argument("--threads", type=int, help="torch threads per cell (default: CPU cores // workers)")
    add_feature_cache(p, "OUT/feature-cache, shared by the cells")
    p.add_argument("--no-feature-cache", action="store_true", help="compute every cell's features itself")
    p.add_argument("--backend", choices=["process", "ray"], default="process",
                   help="where cells run: worker processes here, or Ray tasks (pip install 'wvn-plugins[ray]')")
    p.add_argument("--address", metavar="HOST:PORT",
                   help="--backend ray: the cluster's head node (default: a local Ray instance of this machine)")
    p.add_argument("--gpus-per-cell", type=float, default=0.0, help="--backend ray: GPUs each cell's task declares")
    p.add_argument("--ship-recordings", action="store_true",
                   help="--backend ray: send the recordings to the nodes through Ray's object store, for nodes that "
                   "do not mount them (OUT and the feature cache must still be shared)")
    p.set_defaults(func=cmd_study)

    cache = sub.add_parser("cache", help="inspect or empty a feature cache folder",
                           description="A feature cache (`wvn run --feature-cache DIR`, one per study) keeps what "
                           "the backbone gave for each frame (docs/features.md, \"Feature cache\").")
    cache_sub = cache.add_subparsers(title="cache commands", metavar="ACTION", required=True)
    for name, text in (("info", "entries and bytes the folder holds"), ("clear", "remove every entry")):
        p = cache_sub.add_parser(name, help=text, description=text)
        p.add_argument("folder", help="a feature cache folder")
        p.set_defaults(func=cmd_cache, action=name)
    return parser


def add_feature_cache(parser: argparse.ArgumentParser, default: str | None = None) -> None:
    parser.add_argument("--feature-cache", metavar="DIR",
                        help="keep the backbone's features in DIR and reuse those there (docs/features.md)"
                        + (f" (default: {default})" if default else ""))
    parser.add_argument("--feature-cache-limit", default="20G", metavar="SIZE",
                        help="the cache folder's size beyond which its least recently used entries go")


def add_overwrite(parser: argparse.ArgumentParser, whose: str = "an earlier run's") -> None:
    parser.add_argument("--overwrite", action="store_true",
                        help=f"replace {whose} outputs in --out (a folder that holds files is refused otherwise)")


def add_overrides(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a config key, e.g. --set learning.lr=0.0005 (repeatable)",
    )


def add_rerun(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--rerun", metavar="FILE.rrd",
                        help="also write the run as a Rerun recording (the 'rerun' observer; needs "
                        "pip install 'wvn-plugins[viz]'); same as --set observers.rerun.params.path=FILE.rrd")
    parser.add_argument("--rerun-connect", metavar="URL", nargs="?", const=RERUN_VIEWER,
                        help=f"stream the run to a running Rerun viewer instead (default URL {RERUN_VIEWER})")


RERUN_VIEWER = "rerun+http://127.0.0.1:9876/proxy"


def add_report(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--report", action="store_true",
                        help="also write OUT/report.html at the end, as wvn report OUT does")


def end_report(args, out) -> list[str]:
    """--report: OUT/report.html written (its path, for the summary's "wrote:" line)."""
    if not args.report:
        return []
    from .report.html import write_report

    return [str(write_report(out))]


def rerun_overrides(args) -> list[str]:
    """--rerun and --rerun-connect as the config overrides they stand for."""
    from pathlib import Path

    if not (args.rerun or args.rerun_connect):
        return []
    out = ["observers.rerun.enabled=true"]
    if args.rerun:
        out.append(f"observers.rerun.params.path={json.dumps(str(Path(args.rerun).resolve()))}")
    if args.rerun_connect:
        out.append(f"observers.rerun.params.connect={json.dumps(args.rerun_connect)}")
    return out


# --- commands --------------------------------------------------------------------------


def cmd_plugins(args) -> int:
    from .plugin.registry import get_registry

    registry = get_registry()
    listed = {slot: sorted([*plugins.values(), *(info for (s, _), infos in registry.clashes.items() if s == slot
                                                   for info in infos)], key=lambda i: (i.name, i.distribution))
              for slot, plugins in registry.plugins.items()}
    if args.json:
        out: dict[str, object] = {
            slot: [
                {
                    "name": info.name, "distribution": info.distribution, "version": info.version,
                    "summary": info.cls.summary(), "clash": (slot, info.name) in registry.clashes,
                    "params": {k: {"type": _type(f.annotation), "default": f.default, "help": f.description or ""}
                               for k, f in info.cls.Params.model_fields.items()},
                    **({"enabled_by_default": getattr(info.cls, "enabled_by_default", False)} if slot == "observer"
                       else {}),
                }
                for info in infos
            ]
            for slot, infos in listed.items()
        }
        out["module_observers"] = [{"name": m.name, "distribution": m.distribution, "version": m.version,
                                    "hooks": list(m.hooks), "enabled_by_default": True}
                                   for m in registry.module_observers.values()]
        out["failed"] = [{"distribution": f.distribution, "entry_point": f.entry_point, "cause": f.cause}
                         for f in registry.failures]
        out["unmatched"] = registry.unmatched
        out["clashes"] = [{"slot": slot, "name": name, "distributions": sorted(i.distribution for i in infos)}
                          for (slot, name), infos in registry.clashes.items()]
        print(json.dumps(out, indent=2, default=repr))
        return 0
    for slot, infos in listed.items():
        print(f"{slot}:")
        if not infos and not (slot == "observer" and registry.module_observers):
            print("  (none)")
        for info in infos:
            clash = "  [CLASH: unusable, see below]" if (slot, info.name) in registry.clashes else ""
            if slot == "observer" and not clash:
                clash = ("  [on unless observers.{0}.enabled: false]" if getattr(info.cls, "enabled_by_default", False)
                         else "  [off unless observers.{0}.enabled: true]").format(info.name)
            print(f"  {info.name}  [{info.distribution} {info.version}]  {info.cls.summary()}{clash}")
            for key, field in info.cls.Params.model_fields.items():
                print(f"      {key}: {_type(field.annotation)} = {field.default!r}  {field.description or ''}".rstrip())
        if slot == "observer":
            for m in registry.module_observers.values():
                print(f"  {m.name}  [{m.distribution} {m.version}]  hooks {', '.join(m.hooks)}  "
                      f"[module: on unless observers.{m.name}.enabled: false]")
        print()
    if registry.clashes:
        print("name clashes (a config naming one of these fails; everything else works):")
        for slot, name in registry.clashes:
            print(f"  {registry.clash_message(slot, name)}")
    if registry.failures:
        print("failed to load:")
        for f in registry.failures:
            print(f"  {f.distribution} {f.version} (entry point '{f.entry_point}'): {f.cause}")
    if registry.skipped:
        print(f"not loaded (WVN_DISABLE_PLUGIN_AUTOLOAD / WVN_LOAD_PLUGINS): {', '.join(registry.skipped)}")
    if registry.unmatched:
        print(registry.unmatched_message())
    return 0


def cmd_presets(args) -> int:
    from .config import presets

    for name, preset in presets().items():
        slots = ", ".join(
            f"{slot}={(preset.get(slot) or {}).get('name', '?')}" for slot in ("backbone", "subsampler", "inference")
        )
        print(f"{name:12s} {slots}\n{'':12s} {preset.get('description', '')}")
    return 0


def cmd_config_show(args) -> int:
    from .config import load_config, value_origins

    config = load_config(args.config, args.overrides)
    if not args.origin:
        print(config.to_yaml(), end="")
        return 0
    origins = value_origins(args.config, config)
    for item in args.overrides:
        key = item.partition("=")[0].strip()
        origins.update({k: f"--set {item}" for k in origins if k == key or k.startswith(key + ".")})
    values = dict(_flat(config.model_dump()))
    width = min(max(len(f"{key} = {values[key]}") for key in origins), 52)
    for key, source in origins.items():
        print(f"{f'{key} = {values[key]}':{width}}   {source}")
    return 0


def _flat(data: dict, prefix: str = ""):
    for key, value in data.items():
        if isinstance(value, dict):
            yield from _flat(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def cmd_config_check(args) -> int:
    from .config import load_config

    config = load_config(args.config, args.overrides)
    print(f"{args.config}: ok (backbone={config.backbone.name}, subsampler={config.subsampler.name}, "
          f"score={config.score.name}, inference={config.inference.name})")
    return 0


def cmd_run(args) -> int:
    from pathlib import Path

    from .config import load_config
    from .core.errors import ConfigError
    from .report.metrics import RunMetrics
    from .report.summary import summary
    from .runtime.replay import Replay

    cache = feature_cache(args)
    if args.resume:
        if args.config or args.recording or args.overrides or args.overwrite or rerun_overrides(args):
            raise ConfigError("--resume OUT continues with the config and recording saved in OUT (its observers "
                              "too); give no CONFIG, --recording, --set, --rerun or --overwrite with it")
        out = Path(args.resume)
        replay = Replay.resume(out, progress=not args.quiet, stop_at=args.stop_at, feature_cache=cache)
    else:
        missing = [name for name, value in (("CONFIG", args.config), ("--recording", args.recording),
                                            ("--out", args.out)) if not value]
        if missing:
            raise ConfigError(f"wvn run needs {', '.join(missing)}: wvn run CONFIG --recording DIR --out OUT "
                              "(or wvn run --resume OUT)")
        config = load_config(args.config, [*args.overrides, *rerun_overrides(args)])
        out = Path(args.out)
        replay = Replay(config, args.recording, out, progress=not args.quiet, stop_at=args.stop_at,
                        overwrite=args.overwrite, feature_cache=cache)
    metrics = replay.run()
    print(summary(RunMetrics.model_validate(metrics), out, also=[*replay.observers.outputs(), *end_report(args, out)]))
    status = 130 if metrics["interrupted"] and args.stop_at is None else 0
    return 1 if untrained(metrics, out) and status == 0 else status


def cmd_live(args) -> int:
    from pathlib import Path

    from .config import load_config
    from .report.metrics import RunMetrics
    from .report.summary import summary
    from .runtime.live import LiveRun
    from .data.sources import RecordingPlayback

    config = load_config(args.config, [*args.overrides, *rerun_overrides(args)])
    live = LiveRun(config, RecordingPlayback(args.recording, args.speed), args.out, duration=args.duration,
                   learner_threads=args.learner_threads, overwrite=args.overwrite,
                   progress_period=None if args.quiet else 10.0)
    live.start()
    print(f"live: feature process pid {os.getpid()} ({live.threads['feature']} threads), learning process pid "
          f"{live.learner_pid} ({live.threads['learner']}); playing {args.recording} at {args.speed:g}x", flush=True)
    metrics = live.run()
    out = Path(args.out)
    print(summary(RunMetrics.model_validate(metrics), out, also=[*live.observers.outputs(), *end_report(args, out)]))
    status = 130 if metrics["interrupted"] else 0
    return 1 if untrained(metrics, Path(args.out)) and status == 0 else status


def cmd_ros1(args) -> int:
    from pathlib import Path

    from .config import load_config
    from .report.metrics import RunMetrics
    from .report.summary import summary
    from .runtime.ros1.node import Ros1Node

    config = load_config(args.config, args.overrides)
    node = Ros1Node(config, args.params, args.out, duration=args.duration, learner_threads=args.learner_threads,
                    argv=args.remap)
    metrics = node.run()
    print(summary(RunMetrics.model_validate(metrics), Path(args.out), also=node.live.observers.outputs() if node.live else []))
    return 130 if metrics["interrupted"] else 0


def cmd_predict(args) -> int:
    from .runtime.predict import predict_folder

    result = predict_folder(args.model, args.images, args.out, labels=args.labels, overlays=args.overlays,
                            progress=not args.quiet, overwrite=args.overwrite)
    line = f"{result['images']} images -> {args.out} at {result['frames_per_s']:.1f} images/s; threshold " \
           f"{result['threshold']:.3f}"
    if result["auroc"] is not None:
        line += f"; AUROC {result['auroc']:.3f}, accuracy at threshold {result['accuracy']:.3f}"
    print(line)
    for problem in result["failed"]:
        print(f"skipped: {problem}", file=sys.stderr)
    return 0


def cmd_recording_check(args) -> int:
    from .data.recording import Recording

    rec = Recording(args.folder)
    t0, t1 = rec.time_span()
    cams = ", ".join(f"{name} ({c.width}x{c.height}, {rec.frame_count(name)} frames"
                     f"{', labels' if rec.has_labels(name) else ''}"
                     f"{'' if c.use_for_training else ', inference only'})" for name, c in rec.cameras.items())
    print(f"{args.folder}: ok; {t1 - t0:.1f} s, {rec.state_count} states; cameras: {cams}")
    return 0


def cmd_sim(args) -> int:
    from .data.recording import Recording
    from .data.sim import parse_focal, parse_size, simulate

    out = simulate(args.out, world=args.world, seed=args.seed, duration=args.duration, size=parse_size(args.size),
                   focal=None if args.focal is None else parse_focal(args.focal), camera_height=args.camera_height,
                   pitch=args.pitch, fps=args.fps, rate=args.rate, speed=args.speed, rear=args.rear_camera,
                   heldout=args.heldout, progress=not args.quiet)
    rec = Recording(out)
    frames = ", ".join(f"{rec.frame_count(c)} frames of '{c}'" for c in rec.cameras)
    print(f"{out}: {rec.state_count} states, {frames}; {args.heldout} held-out views in {out / 'heldout'} "
          f"(world {args.world})")
    return 0


def cmd_navigate(args) -> int:
    from .config import load_config
    from .core.errors import ConfigError, InputError
    from .data.sim import parse_size
    from .runtime.navigate import navigate, resume_navigation

    if args.resume:
        if args.config or args.out or args.overrides or args.goal or rerun_overrides(args):
            raise ConfigError("--resume OUT continues with the config, world and goals saved in OUT (its observers "
                              "too); give no CONFIG, --out, --goal, --set or --rerun with it")
        metrics = resume_navigation(args.resume, progress=not args.quiet)
        out = args.resume
    else:
        if not (args.config and args.out):
            raise ConfigError("wvn navigate needs CONFIG and --out: wvn navigate CONFIG --world W --seed S --out OUT "
                              "(or wvn navigate --resume OUT)")
        goals = []
        for k, text in enumerate(args.goal):
            try:
                x, y = (float(v) for v in text.split(","))
            except ValueError:
                raise InputError(f"--goal {k + 1} = '{text}': expected X,Y in world metres, e.g. 12.5,-3") from None
            goals.append((x, y))
        metrics = navigate(load_config(args.config, [*args.overrides, *rerun_overrides(args)]), args.out, world=args.world, seed=args.seed,
                           baseline=args.baseline, goals=goals or None, count=args.goals, teach=args.teach,
                           size=parse_size(args.size), progress=not args.quiet, overwrite=args.overwrite)
        out = args.out
    print(navigation_table(metrics, out))
    return 0


def navigation_table(metrics: dict, out) -> str:
    rows = [f"{'goal':>4}  {'status':<12} {'time s':>7} {'path m':>7} {'mud s':>6} {'collisions':>10}"]
    for k, g in enumerate(metrics["goals"]):
        rows.append(f"{k + 1:>4}  {g['status']:<12} {g['time_s']:>7.1f} {g['path_length_m']:>7.1f} {g['mud_s']:>6.1f} "
                    f"{g['collisions']:>10}" + (f"  {g['message']}" if g["message"] else ""))
    s, loop = metrics["summary"], metrics["timings_ms"].get("loop", {})
    rows.append(f"{metrics['baseline']} in {metrics['world']} (seed {metrics['seed']}): {s['reached']} of {s['goals']} "
                f"goals reached, {s['mud_s']:.1f} s in mud, {s['collisions']} collisions"
                + (f"; mapping + planning + following {loop['mean']:.1f} ms per frame (mean)" if loop else "")
                + ("; interrupted: continue with wvn navigate --resume " + str(out) if metrics["interrupted"] else ""))
    rows.append(f"pictures and metrics.json in {out}"
                + "".join(f"; wrote {place}" for place in metrics.get("observer_outputs", [])))
    return "\n".join(rows)


def cmd_demo(args) -> int:
    from .runtime.demo import run_demo, table

    result = run_demo(args.out, seed=args.seed, duration=args.duration, progress=not args.quiet)
    print(f"\ndemo finished in {result['wall_s']:.0f} s\n{table(result, args.out)}")
    return 0


def cmd_convert(args) -> int:
    from .data.convert import convert

    print(convert(args.bag, args.out, args.topics, progress=not args.quiet).summary())
    return 0


def cmd_report(args) -> int:
    from .report.html import write_report

    path = write_report(args.folder, heldout=args.heldout)
    print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB, self-contained: open it in any browser)")
    return 0


def feature_cache(args):
    """The FeatureCache of --feature-cache (None without it)."""
    from .core.cache import FeatureCache

    return FeatureCache(args.feature_cache, cache_limit(args)) if args.feature_cache else None


def cache_limit(args) -> int:
    from .core.errors import ConfigError
    from .core.cache import parse_size

    try:
        return parse_size(args.feature_cache_limit)
    except ValueError as exc:
        raise ConfigError(f"--feature-cache-limit: {exc}") from None


def cmd_study(args) -> int:
    from .core.errors import ConfigError
    from .runtime.study.pool import ProcessPool  # a light import: the workers start before the heavy ones below

    if args.no_feature_cache and args.feature_cache:
        raise ConfigError("--feature-cache DIR and --no-feature-cache contradict each other; give one")
    if args.backend != "ray" and (args.address or args.gpus_per_cell or args.ship_recordings):
        raise ConfigError("--address, --gpus-per-cell and --ship-recordings are for --backend ray; add it, or leave "
                          "them out")
    cache = False if args.no_feature_cache else args.feature_cache
    ray = pool = None
    if args.backend == "ray":
        from .runtime.study.ray_backend import RayBackend

        ray = RayBackend(args.address, threads=args.threads or 1, gpus=args.gpus_per_cell, ship=args.ship_recordings)
        ray.connect()  # an address that does not answer stops the study before anything runs
    else:
        pool = ProcessPool(args.workers, args.threads).start()
    try:
        from .runtime.study import run_study

        return 1 if run_study(args.study, out=args.out, workers=args.workers, threads=args.threads,
                              feature_cache=cache, feature_cache_limit=cache_limit(args),
                              backend=ray or pool)["failed"] else 0
    finally:
        if pool is not None:
            pool.close()


def cmd_cache(args) -> int:
    from pathlib import Path

    from .core.cache import FeatureCache
    from .core.errors import InputError

    folder = Path(args.folder)
    if not folder.is_dir():
        raise InputError(f"feature cache '{folder}' is not a folder; expected one given to --feature-cache")
    cache = FeatureCache(folder)
    if args.action == "clear":
        print(f"{folder}: removed {cache.info()['entries']} entries, {_size(cache.clear())} freed")
    else:
        info = cache.info()
        print(f"{folder}: {info['entries']} entries, {_size(info['bytes'])}")
    return 0


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024:
            return f"{n:.0f} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def untrained(metrics: dict, out) -> bool:
    """A run that ended without a single training step says so (and exits 1 unless interrupted): its model.pt
    is untrained."""
    if metrics["training"]["steps"]:
        return False
    learning, mission = metrics["config"]["learning"], metrics["mission"]
    start = metrics["t_start"] if metrics["t_start"] is not None else 0.0
    reached = (metrics["mission"]["curve"]["t"] or [start])[-1] - start
    print(f"wvn: no training step ran, so {out}/model.pt is untrained: the mission graph reached "
          f"{mission['valid_nodes'] if mission['valid_nodes'] is not None else '?'} valid nodes in {reached:.1f} s "
          f"and training starts once more than learning.min_valid_nodes = {learning['min_valid_nodes']} exist "
          "(a longer drive, or a later --stop-at)", file=sys.stderr)
    return True


def _type(annotation) -> str:
    name = getattr(annotation, "__name__", None) if isinstance(annotation, type) else None
    return name or str(annotation).replace("typing.", "")


if __name__ == "__main__":
    sys.exit(main())
