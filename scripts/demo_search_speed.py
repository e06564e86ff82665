"""Time the grasp demo search and check what it finds (issue 18; docs/grasping.md).

For each library object, on its canonical source scene (or, with ``--as-mesh``, on a scene of
the object exported as an STL mesh, so that the search sees a user's mesh): one
:func:`~sparsedff.sim.demo_search.synthesize_demo` of each seed, timed, then (canonical scenes
only) the demo re-placed ``--replacements`` times (:func:`~sparsedff.sim.demo_store.replacement_trials`).
One JSON line per search. Runs against whatever ``sparsedff`` is importable (point
``PYTHONPATH`` at another checkout's ``src`` to time it side by side; ``--workers`` is ignored
by code without the option)::

    python scripts/demo_search_speed.py --objects box1,bowl1,drill,mug --workers 2
    python scripts/demo_search_speed.py --objects mug,drill --as-mesh --seeds 0,1 --workers 2 --out runs/demo
"""

from __future__ import annotations

import argparse
import inspect
import json
import tempfile
import time
from pathlib import Path


def _mesh_scene(name: str, out: Path) -> dict:
    """A scene of library object ``name`` exported as an STL mesh (its visual triangles)."""
    import numpy as np
    import trimesh

    from sparsedff.sim.objects import make_object
    from sparsedff.sim.tabletop import SceneRequest, render_scene

    asset = make_object(name)
    parts = [trimesh.Trimesh(p.vertices + np.asarray(b.pos), p.faces, process=False) for b in asset.bodies for p in b.visuals]
    path = out / f"{name}_mesh.stl"
    trimesh.util.concatenate(parts).export(path)
    return render_scene(SceneRequest(object=str(path)), out / f"{name}_mesh_scene")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", default="box1,bowl1,drill,mug")
    parser.add_argument("--seeds", default="0")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--replacements", type=int, default=10)
    parser.add_argument("--as-mesh", action="store_true")
    parser.add_argument("--out", type=Path, help="where the mesh scenes go (default: temporary)")
    args = parser.parse_args()

    from sparsedff.hand.hands import load_hand
    from sparsedff.sim.demo_search import synthesize_demo
    from sparsedff.sim.demo_store import canonical_source_request, replacement_trials
    from sparsedff.sim.handsim import settled_gt

    kw = {"workers": args.workers} if "workers" in inspect.signature(synthesize_demo).parameters else {}
    hand = load_hand()
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        for name in args.objects.split(","):
            request = canonical_source_request(name)
            gt = _mesh_scene(name, out) if args.as_mesh else settled_gt(request)
            for seed in (int(s) for s in args.seeds.split(",")):
                start = time.perf_counter()
                demo = synthesize_demo(gt, seed=seed, hand=hand, **kw)
                record = {"object": name, "mesh": args.as_mesh, "seed": seed, "workers": kw.get("workers", 1),
                          "search_s": round(time.perf_counter() - start, 1), "counts": demo.extra["demo"]["counts"],
                          "passes": demo.extra["demo"]["perturbation_passes"]}
                if not args.as_mesh and args.replacements:
                    outcomes = replacement_trials(request, demo, args.replacements, seed=0, hand=hand)
                    record["replacements"] = f"{sum(o.success for o in outcomes)}/{args.replacements}"
                print(json.dumps(record), flush=True)


if __name__ == "__main__":
    main()
