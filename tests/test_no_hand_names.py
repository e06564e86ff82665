"""Nothing Shadow-specific outside the hand description files: no Shadow Hand joint, link or
collision-geom name appears in ``src/`` except in ``sparsedff/data/hands/``."""

from __future__ import annotations

import re
from pathlib import Path

from sparsedff.hand.hands import load_hand

SRC = Path(__file__).resolve().parent.parent / "src" / "sparsedff"
DESCRIPTIONS = SRC / "data" / "hands"
#: Names that are also plain words of the library's vocabulary.
GENERIC = {"palm"}


def shadow_names() -> set[str]:
    hand = load_hand("shadow")
    names = {*hand.joint_names, *hand.locked_joint_names, *hand.link_names, *hand.primitives.names,
             *hand.description.collision.exclude_geoms}
    return names - GENERIC


def test_no_shadow_hand_name_outside_the_descriptions() -> None:
    names = shadow_names()
    assert {"FFJ3", "THJ0", "WRJ1", "thdistal", "lfmetacarpal", "V_thbase"} <= names
    pattern = re.compile(r"\b(" + "|".join(sorted(map(re.escape, names), key=len, reverse=True)) + r")\b|\b(FF|MF|RF|LF|TH|WR)J\d")
    found = []
    for path in sorted(SRC.rglob("*")):
        if not path.is_file() or DESCRIPTIONS in path.parents or path.suffix not in {".py", ".yaml", ".json", ".md", ".txt"}:
            continue
        if path.parent.name == "demos" or "demos" in path.parts:
            continue  # stored poses name their hand's joints by design (they are the hand's data)
        for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
            m = pattern.search(line)
            if m:
                found.append(f"{path.relative_to(SRC)}:{i}: {m.group(0)}")
    assert not found, "Shadow Hand names outside the hand descriptions:\n" + "\n".join(found)
