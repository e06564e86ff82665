"""Which fingers hold a demo's object at the end of its squeeze (diagnosis).

Executes each demo on its object's canonical source scene with the benchmark's lift test and
prints the outcome, the fingers with a link on the object (the demo search's
``hold_fingers`` check, :func:`~sparsedff.sim.demo_search.holding_fingers`) and the normal force
per (link, part)::

    python scripts/demo_holds.py --hand inspire bowl1 box1 drill          # the stored demos
    python scripts/demo_holds.py --hand inspire bowl1 --pose /tmp/hold/bowl1.json
"""

from __future__ import annotations

import argparse
from collections import defaultdict

from sparsedff.hand.hands import load_hand
from sparsedff.hand.pose import read_pose
from sparsedff.sim.demo_search import hand_chains, holding_fingers
from sparsedff.sim.demo_store import canonical_source_request, stored_demo
from sparsedff.sim.grasp import run_trial
from sparsedff.sim.handsim import build_grasp_sim, settled_gt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("objects", nargs="+", help="library objects (their canonical source scenes)")
    parser.add_argument("--hand", default="shadow", help="a built-in hand or a sparsedff-hand/1 file")
    parser.add_argument("--pose", default=None, help="a demo file to judge instead of the stored demo (one object)")
    args = parser.parse_args()
    hand = load_hand(args.hand)
    for name in args.objects:
        demo = read_pose(args.pose, hand)[0] if args.pose else stored_demo(name, hand)
        sim = build_grasp_sim(settled_gt(canonical_source_request(name)), hand=hand)
        chains = hand_chains(sim)
        outcome = run_trial(sim, demo)
        force: dict[tuple[str, str | None], float] = defaultdict(float)
        for c in outcome.contacts_grasped:
            if c.other == "object":
                force[(c.hand_link, c.part)] += c.normal_force_n
        fingers = sorted(chains.fingers[i] for i in holding_fingers(outcome.contacts_grasped, chains, hand))
        print(f"{name}: {outcome.reason}, lift {outcome.lift_m * 100:.1f} cm; fingers holding: {', '.join(fingers) or 'none'}")
        for (link, part), n in sorted(force.items()):
            print(f"  {link} on {part}: {n:.1f} N")


if __name__ == "__main__":
    main()
