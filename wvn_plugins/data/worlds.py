"""The simulator's world families and the class table they share (docs/recordings.md).

Pure data, so that `wvn sim --help` lists the families without loading the renderer
(`wvn_plugins.sim` builds and draws them). A class id means the same in every family;
park's ids 0-7 are the original ones. Labels are a class's own (docs/recordings.md: 255
traversable, 0 untraversable, 127 ignore); traction is a family's: the same class may
be firmer in one world than in another.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import yaml

from ..core.errors import InputError

TRAVERSABLE, UNTRAVERSABLE, IGNORE = 255, 0, 127  # the label values of docs/recordings.md

CLASS_NAMES = ("grass", "tall_grass", "path", "mud", "trunk", "bush", "wall", "sky",
               "ivy", "brushwood", "leaf_litter", "forest_floor", "bog", "log", "root")
(GRASS, TALL_GRASS, PATH, MUD, TRUNK, BUSH, WALL, SKY,
 IVY, BRUSHWOOD, LEAF_LITTER, FOREST_FLOOR, BOG, LOG, ROOT) = range(len(CLASS_NAMES))
CLASS_LABELS = {GRASS: TRAVERSABLE, TALL_GRASS: TRAVERSABLE, PATH: TRAVERSABLE, MUD: UNTRAVERSABLE,
                TRUNK: UNTRAVERSABLE, BUSH: UNTRAVERSABLE, WALL: UNTRAVERSABLE, SKY: IGNORE,
                IVY: TRAVERSABLE, BRUSHWOOD: UNTRAVERSABLE, LEAF_LITTER: TRAVERSABLE, FOREST_FLOOR: TRAVERSABLE,
                BOG: UNTRAVERSABLE, LOG: UNTRAVERSABLE, ROOT: UNTRAVERSABLE}

# what a class is in a world, as heldout/classes.yaml writes it
GROUND, LOW_TRACTION, OBSTACLE, SKY_ROLE = "ground", "low_traction", "obstacle", "sky"


@dataclass(frozen=True)
class Family:
    """A kind of world: its ground classes with their traction (measured / commanded speed) and its obstacles.

    Ground whose label is untraversable is low-traction ground: the drive crosses it once
    and the traction score should mark it; obstacles are never driven on.
    """

    name: str
    description: str  # one line, for `wvn sim --help`
    traction: dict[int, float]
    obstacles: tuple[int, ...]

    @property
    def classes(self) -> tuple[int, ...]:
        """Every class this family's views can show, sky included, in id order."""
        return tuple(sorted({*self.traction, *self.obstacles, SKY}))

    @property
    def low_traction(self) -> tuple[int, ...]:
        return tuple(c for c in self.traction if CLASS_LABELS[c] == UNTRAVERSABLE)

    def role(self, cls: int) -> str:
        if cls == SKY:
            return SKY_ROLE
        if cls in self.obstacles:
            return OBSTACLE
        return LOW_TRACTION if cls in self.low_traction else GROUND

    def class_table(self) -> dict[int, dict]:
        """id -> name, label, role and (ground only) traction: what heldout/classes.yaml holds."""
        return {c: {"name": CLASS_NAMES[c], "label": CLASS_LABELS[c], "role": self.role(c),
                    **({"traction": self.traction[c]} if c in self.traction else {})} for c in self.classes}


FAMILIES = {f.name: f for f in (
    Family("park", "the original: a gravel trail through grass and tall grass, mud, trunks, bushes, a wall",
           {GRASS: 1.0, TALL_GRASS: 0.9, PATH: 1.0, MUD: 0.15}, (TRUNK, BUSH, WALL)),
    Family("photo", "tiles cut from real photographs only: a forest-floor path in ground ivy, mud, brushwood, trunks",
           {IVY: 0.92, PATH: 1.0, MUD: 0.2}, (TRUNK, BRUSHWOOD)),
    Family("forest", "a leaf-litter trail in hard sun flecks and shade, a bog, trunks, fallen logs, roots",
           {LEAF_LITTER: 1.0, FOREST_FLOOR: 0.85, BOG: 0.1}, (TRUNK, LOG, ROOT)),
    Family("meadow", "a mown strip through traversable tall grass, look-alike bushes, mud, drifting clouds",
           {GRASS: 1.0, TALL_GRASS: 0.85, MUD: 0.2}, (BUSH,)),
)}


def family(name: str) -> Family:
    """The family called `name`; an unknown name raises InputError listing the known ones."""
    if name not in FAMILIES:
        raise InputError(f"world = {name!r} (--world): no such world family; expected one of {', '.join(FAMILIES)}")
    return FAMILIES[name]


def read_classes(heldout: str | Path) -> dict[int, dict]:
    """The class table a simulated recording's heldout/classes.yaml holds: id -> name, label, role, traction."""
    path = Path(heldout) / "classes.yaml"
    try:
        return {int(c): spec for c, spec in yaml.safe_load(path.read_text())["classes"].items()}
    except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError) as exc:
        raise InputError(f"{path}: not a class table written by wvn sim ({exc}); simulate the recording again") from exc
