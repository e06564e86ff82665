"""Markdown tables of a hand, generated from the model (used by ``docs/hand.md``).

``python -m sparsedff.hand.describe [HAND]`` prints the tables of a hand (default: the Shadow
Hand); a test checks that ``docs/hand.md`` contains them verbatim for every built-in hand, so
the documentation cannot drift from the model.
"""

from __future__ import annotations

import math

import numpy as np

from sparsedff.hand.geometry import PRIMITIVE_TYPES
from sparsedff.hand.model import HandModel


def _num(v: float) -> str:
    return "∞" if v == math.inf else "−∞" if v == -math.inf else f"{v:.3f}".replace("-", "−")


def _mm(values: np.ndarray) -> str:
    return " × ".join(f"{1000 * v:.2f}" for v in values)


def joint_table(hand: HandModel) -> str:
    """The joint vector: index, name, type, link, limits, coupling."""
    coupled = {c.joint: c for c in hand.couplings}
    lines = [
        "| # | joint | type | link | lower | upper | coupling |",
        "|---|---|---|---|---|---|---|",
    ]
    for i, j in enumerate(hand.joints):
        c = coupled.get(j.name)
        note = f"= {c.coef:.4f} · {c.source} (± {c.tolerance:.3f})" if c else "free"
        lines.append(
            f"| {i} | {j.name} | {j.type} | {hand.link_names[j.link]} | {_num(j.lower)} | {_num(j.upper)} | {note} |"
        )
    return "\n".join(lines)


def locked_table(hand: HandModel) -> str:
    """Locked joints (above the root frame) and their ranges."""
    lines = ["| locked joint | type | lower | upper |", "|---|---|---|---|"]
    for j in hand.locked:
        lines.append(f"| {j.name} | {j.type} | {_num(j.lower)} | {_num(j.upper)} |")
    return "\n".join(lines)


def coupling_table(hand: HandModel) -> str:
    """Tendon couplings ``q[joint] ≈ coef·q[source] + offset``."""
    lines = ["| joint | follows | coef | offset | tolerance | tendon |", "|---|---|---|---|---|---|"]
    for c in hand.couplings:
        lines.append(
            f"| {c.joint} | {c.source} | {c.coef:.6f} | {c.offset:.3f} | {c.tolerance:.4f} | {c.tendon} |"
        )
    return "\n".join(lines)


def link_table(hand: HandModel) -> str:
    """Links in FK order with their parents and depth."""
    lines = ["| # | link | parent | depth |", "|---|---|---|---|"]
    for i, name in enumerate(hand.link_names):
        parent = hand.link_parents[i]
        lines.append(f"| {i} | {name} | {hand.link_names[parent] if parent >= 0 else '—'} | {hand.link_depth[i]} |")
    return "\n".join(lines)


def primitive_table(hand: HandModel) -> str:
    """Collision primitives: geom, link, type, size (mm, MuJoCo's geom_size), keypoints."""
    prims = hand.primitives
    lines = ["| geom | link | type | size (mm) |", "|---|---|---|---|"]
    for i, name in enumerate(prims.names):
        kind = PRIMITIVE_TYPES[int(prims.types[i])]
        used = {"sphere": 1, "capsule": 2, "cylinder": 2}.get(kind, 3)
        lines.append(f"| {name} | {hand.link_names[prims.links[i]]} | {kind} | {_mm(prims.sizes[i, :used])} |")
    return "\n".join(lines)


def fit_table(hand: HandModel) -> str:
    """Collision meshes fitted by primitives: geom, kind, volume, mean and max surface error."""
    lines = ["| geom | link | fitted | volume (cm³) | mean error (mm) | max error (mm) |", "|---|---|---|---|---|---|"]
    for name, fit in hand.mesh_fits.items():
        link = hand.link_names[hand.primitives.links[hand.primitives.names.index(name)]]
        lines.append(f"| {name} | {link} | {fit.kind} | {1e6 * fit.volume:.1f} | {1000 * fit.mean_error_m:.2f} | "
                     f"{1000 * fit.max_error_m:.2f} |")
    return "\n".join(lines)


def describe_markdown(hand: HandModel) -> str:
    """All tables, with headings, as one markdown fragment (with the mesh fits, if any)."""
    keypoints = np.bincount(hand.keypoints.links, minlength=hand.num_links)
    with_points = ", ".join(f"{hand.link_names[i]} {k}" for i, k in enumerate(keypoints) if k)
    fits = ([f"#### Fitted collision meshes ({len(hand.mesh_fits)})", fit_table(hand)] if hand.mesh_fits else [])
    return "\n\n".join(
        [
            f"#### Joint vector ({hand.num_joints} joints, {len(hand.free_joint_names)} free)",
            joint_table(hand),
            "#### Locked joints",
            locked_table(hand),
            "#### Couplings",
            coupling_table(hand),
            f"#### Links ({hand.num_links})",
            link_table(hand),
            f"#### Collision primitives ({len(hand.primitives)})",
            primitive_table(hand),
            *fits,
            f"Self-penetration keypoints ({len(hand.keypoints)}): {with_points}.",
        ]
    )


if __name__ == "__main__":
    import sys

    from sparsedff.hand.hands import load_hand

    print(describe_markdown(load_hand(sys.argv[1] if len(sys.argv) > 1 else "shadow")))
