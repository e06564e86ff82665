# The refactoring reference (issue 15): a small fixed suite that covers a rigid same-object
# grasp, a cross-category grasp, an articulated toy and a touch. A change that must leave every
# result where it is runs it before and after and compares the two runs with
# `python scripts/reference/compare.py BEFORE AFTER` (poses to 1e-9, every success and reason):
#   sparsedff bench run --suite scripts/reference/suite.yaml --methods sparsedff,dff,no-refine,no-prune --workers 1 --out runs/ref-before
suite: refactor-reference
tasks:
  - {name: box1_to_box1, demo: {object: box1}, target: {object: box1}, trials: 2, seed: 900}
  - {name: bowl1_to_mug, demo: {object: bowl1}, target: {object: mug}, trials: 2, seed: 901}
  - {name: monkey_to_small_bear, demo: {object: monkey}, target: {object: small_bear}, trials: 2, seed: 902}
  - {name: head_caress_monkey_to_monkey_hug, action: touch, part: head, demo: {object: monkey}, target: {object: monkey_hug}, trials: 2, seed: 903}
