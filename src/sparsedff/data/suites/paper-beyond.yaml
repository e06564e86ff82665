# The paper's "beyond grasping" poses (§4.2, "Pet toy animals"): contact poses judged by the
# body part they touch (sparsedff.sim.touch), not by a lift. The paper shows them in pictures and
# reports no success rates. Run: sparsedff bench run --suite paper-beyond --out runs/paper-beyond
suite: paper-beyond
tasks:
  - {name: head_caress_monkey_to_monkey_hug, action: touch, part: head, demo: {object: monkey}, target: {object: monkey_hug}, trials: 10, seed: 20}
  - {name: rear_pat_monkey_to_small_bear, action: touch, part: rear, demo: {object: monkey}, target: {object: small_bear}, trials: 10, seed: 21}
  - {name: rear_pat_monkey_to_small_bear_clutter, action: touch, part: rear, demo: {object: monkey}, target: {object: small_bear, clutter: 4}, trials: 10, seed: 22}
