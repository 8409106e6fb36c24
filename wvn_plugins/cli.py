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
import textwrap

from .errors import WvnError


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    debug = args.debug or os.environ.get("WVN_DEBUG", "") not in ("", "0")
    if not hasattr(args, "func"):
        parser.print_help()
        return 2
    try:
        return args.func(args) or 0
    except WvnError as exc:
        if debug:
            raise
        print(textwrap.fill(f"wvn: error: {exc}", width=100, break_long_words=False, break_on_hyphens=False),
              file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("wvn: interrupted", file=sys.stderr)
        return 130


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="wvn",
        description="Online self-supervised visual traversability learning (Wild Visual Navigation) "
        "with pluggable backbones, segmenters, scores and inference modes.",
    )
    parser.add_argument("--debug", action="store_true", help="show tracebacks instead of one-paragraph errors")
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")

    p = sub.add_parser("plugins", help="list every discovered plugin per slot, with its parameters")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(func=cmd_plugins)

    p = sub.add_parser("presets", help="list the named pipelines of registry.yaml")
    p.set_defaults(func=cmd_presets)

    config = sub.add_parser("config", help="inspect and validate configs")
    config_sub = config.add_subparsers(title="config commands", metavar="ACTION", required=True)
    for name, func, text in (
        ("show", cmd_config_show, "print the fully resolved config (presets merged, defaults filled)"),
        ("check", cmd_config_check, "validate a config without building anything"),
    ):
        p = config_sub.add_parser(name, help=text, description=text)
        p.add_argument("config", help="a YAML file or a preset name")
        add_overrides(p)
        p.set_defaults(func=func)
    p = sub.add_parser("sim", help="write a simulated demonstration recording with ground-truth labels")
    p.add_argument("out", help="new output folder (docs/recordings.md)")
    p.add_argument("--seed", type=int, default=0, help="world layout, drive noise and sensor noise")
    p.add_argument("--duration", type=float, default=60.0, help="seconds of demonstration")
    p.add_argument("--size", default="320x240", help="image WIDTHxHEIGHT")
    p.add_argument("--fps", type=float, default=10.0, help="camera frames per second")
    p.add_argument("--rate", type=float, default=50.0, help="states per second, a whole multiple of --fps")
    p.add_argument("--speed", type=float, default=1.0, help="commanded forward speed, m/s")
    p.add_argument("--rear-camera", nargs="?", const="infer", choices=["infer", "train"],
                   help="add a rear camera: inference only (the default) or also for training")
    p.add_argument("--heldout", type=int, default=24, help="labelled unseen views written to OUT/heldout/")
    p.set_defaults(func=cmd_sim)
    p = sub.add_parser("convert", help="convert a ROS 1 .bag or ROS 2 bag (sqlite3, MCAP) into a recording")
    p.add_argument("bag", help="a .bag file or a ROS 2 bag folder")
    p.add_argument("out", help="new output folder")
    p.add_argument("--topics", required=True, help="YAML naming the topics, frames and robot (docs/recordings.md)")
    p.set_defaults(func=cmd_convert)
    return parser


def add_overrides(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
        help="override a config key, e.g. --set learning.lr=0.0005 (repeatable)",
    )


# --- commands --------------------------------------------------------------------------


def cmd_plugins(args) -> int:
    from .plugins import get_registry

    registry = get_registry()
    if args.json:
        out = {
            slot: [
                {
                    "name": info.name, "distribution": info.distribution, "version": info.version,
                    "summary": info.cls.summary(),
                    "params": {k: {"type": _type(f.annotation), "default": f.default, "help": f.description or ""}
                               for k, f in info.cls.Params.model_fields.items()},
                }
                for info in sorted(plugins.values(), key=lambda i: i.name)
            ]
            for slot, plugins in registry.plugins.items()
        }
        out["failed"] = [{"distribution": f.distribution, "entry_point": f.entry_point, "cause": f.cause}
                         for f in registry.failures]
        print(json.dumps(out, indent=2, default=repr))
        return 0
    for slot, plugins in registry.plugins.items():
        print(f"{slot}:")
        if not plugins:
            print("  (none)")
        for info in sorted(plugins.values(), key=lambda i: i.name):
            print(f"  {info.name}  [{info.distribution} {info.version}]  {info.cls.summary()}")
            for key, field in info.cls.Params.model_fields.items():
                print(f"      {key}: {_type(field.annotation)} = {field.default!r}  {field.description or ''}".rstrip())
        print()
    if registry.failures:
        print("failed to load:")
        for f in registry.failures:
            print(f"  {f.distribution} {f.version} (entry point '{f.entry_point}'): {f.cause}")
    if registry.skipped:
        print(f"not loaded (WVN_DISABLE_PLUGIN_AUTOLOAD / WVN_LOAD_PLUGINS): {', '.join(registry.skipped)}")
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
    from .config import load_config

    print(load_config(args.config, args.overrides).to_yaml(), end="")
    return 0


def cmd_config_check(args) -> int:
    from .config import load_config

    config = load_config(args.config, args.overrides)
    print(f"{args.config}: ok (backbone={config.backbone.name}, subsampler={config.subsampler.name}, "
          f"score={config.score.name}, inference={config.inference.name})")
    return 0


def cmd_sim(args) -> int:
    from .recording import Recording
    from .sim import parse_size, simulate

    out = simulate(args.out, seed=args.seed, duration=args.duration, size=parse_size(args.size), fps=args.fps,
                   rate=args.rate, speed=args.speed, rear=args.rear_camera, heldout=args.heldout)
    rec = Recording(out)
    frames = ", ".join(f"{rec.frame_count(c)} frames of '{c}'" for c in rec.cameras)
    print(f"{out}: {rec.state_count} states, {frames}; {args.heldout} held-out views in {out / 'heldout'}")
    return 0


def cmd_convert(args) -> int:
    from .convert import convert

    print(convert(args.bag, args.out, args.topics).summary())
    return 0


def _type(annotation) -> str:
    name = getattr(annotation, "__name__", None) if isinstance(annotation, type) else None
    return name or str(annotation).replace("typing.", "")


if __name__ == "__main__":
    sys.exit(main())
