"""``python -m sparsedff.sim.demo`` with another hand: its stored demos are checked (and made)
with the hand's own search settings."""

from __future__ import annotations

import re

from sparsedff.sim.demo import main


def test_check_a_stored_demo_of_another_hand(capsys) -> None:
    main(["drill", "--hand", "panda-gripper", "--check"])
    line = capsys.readouterr().out.strip()
    m = re.fullmatch(r"drill: (\d+)/16 lifted under 5 mm, 5° and σ 0.003 rad", line)
    assert m, line  # the gripper's own jaw noise (3 mm), not the hands' 0.05 rad
    assert int(m.group(1)) >= 10  # a robust demo: it passed 7 of 8 in its search


def test_every_stored_demo_validates_against_its_hand() -> None:
    """Each hand's stored demos are poses of that hand with every joint inside its range (a
    model is fitted from them without ``--clamp``)."""
    from sparsedff.hand.hands import BUILTIN_HANDS, load_hand
    from sparsedff.hand.pose import read_pose
    from sparsedff.sim.demo_store import DEMO_OBJECTS, demo_path

    found = 0
    for name in BUILTIN_HANDS:
        hand = load_hand(name)
        for obj in DEMO_OBJECTS:
            path = demo_path(obj, None, hand.name)
            if path.is_file():
                pose, warnings = read_pose(path, hand)  # a joint out of range would raise
                assert pose.hand == hand.name
                assert all("coupling" in w for w in warnings), warnings  # tendon slack is only a warning
                assert "regenerate" in pose.extra["demo"] and pose.extra["demo"]["replacement"]["successes"] == 10
                found += 1
    assert found >= 7 + 3 + 3  # the Shadow Hand's seven, three for each other hand
