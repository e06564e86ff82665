"""``python -m sparsedff.sim.demo`` with another hand: its stored demos are checked (and made)
with the hand's own search settings."""

from __future__ import annotations

import re

from sparsedff.sim.demo import main


def test_check_a_stored_demo_of_another_hand(capsys) -> None:
    assert main(["drill", "--hand", "panda-gripper", "--check"]) == 0
    line = capsys.readouterr().out.strip()
    m = re.fullmatch(r"drill: (\d+)/16 lifted under 5 mm, 5° and σ 0.003 rad", line)
    assert m, line  # the gripper's own jaw noise (3 mm), not the hands' 0.05 rad
    assert int(m.group(1)) >= 10  # a robust demo: it passed 7 of 8 in its search


def test_a_bad_name_is_one_error_line(capsys) -> None:
    assert main(["no_such_thing", "--check"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("sparsedff: error: no_such_thing: not a library object") and err.count("\n") == 1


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


def test_one_object_gets_every_worker_for_its_search(monkeypatch, tmp_path) -> None:
    """With fewer objects than ``workers``, each search judges its candidates in ``workers``
    processes (one object would leave the other processes idle); otherwise one each."""
    import pytest

    from sparsedff.errors import InputError
    from sparsedff.sim import demo

    calls = []

    def no_demo(gt, seed, config, hand, workers=1):
        calls.append((gt["request"]["object"], seed, workers))
        raise InputError("scene", "no stable grasp found")

    monkeypatch.setattr(demo, "synthesize_demo", no_demo)
    with pytest.raises(InputError, match="box1: no stable grasp found"):
        demo.regenerate_demos(["box1"], out_dir=tmp_path, workers=2)
    assert calls == [("box1", 0, 2), ("box1", 1, 2), ("box1", 2, 2)]  # three seeds, both workers each
    calls.clear()
    with pytest.raises(InputError):
        demo.regenerate_demos(["box1", "drill"], out_dir=tmp_path, workers=1, attempts=1)
    assert calls == [("box1", 0, 1), ("drill", 0, 1)]
