# Issue 4's rigid re-posing targets: the same object moved (x/y within ±8 cm) and turned (yaw
# 0–360°); the benchmark reports the wrist and fingertip error against the demo moved with the
# object (up to the axis symmetry for bowl1, and for the mug, whose stored demo holds the wall).
# Run: sparsedff bench run --suite rigid-reposing --out runs/rigid-reposing
suite: rigid-reposing
tasks:
  - {name: box1_reposed, demo: {object: box1}, target: {object: box1}, trials: 10, seed: 20}
  - {name: mug_reposed, demo: {object: mug}, target: {object: mug}, trials: 10, seed: 21}
  - {name: bowl1_reposed, demo: {object: bowl1}, target: {object: bowl1}, trials: 10, seed: 22}
  - {name: drill_reposed, demo: {object: drill}, target: {object: drill}, trials: 10, seed: 23}
