# The paper's Table 1 (rigid objects), task by task. `paper:` holds the real-robot success rates
# of SparseDFF and of the naive DFF (10 trials each; Wang et al., ICLR 2024, Table 1).
# Run: sparsedff bench run --suite paper-rigid --out runs/paper-rigid
suite: paper-rigid
tasks:
  - {name: box1_to_box1, demo: {object: box1}, target: {object: box1}, trials: 10, seed: 0, paper: {sparsedff: 1.0, dff: 0.9}}
  - {name: box1_to_box2, demo: {object: box1}, target: {object: box2}, trials: 10, seed: 1, paper: {sparsedff: 1.0, dff: 0.0}}
  - {name: drill_to_drill, demo: {object: drill}, target: {object: drill}, trials: 10, seed: 2, paper: {sparsedff: 1.0, dff: 1.0}}
  - {name: bowl1_to_bowl1, demo: {object: bowl1}, target: {object: bowl1}, trials: 10, seed: 3, paper: {sparsedff: 1.0, dff: 1.0}}
  - {name: bowl1_to_bowl2, demo: {object: bowl1}, target: {object: bowl2}, trials: 10, seed: 4, paper: {sparsedff: 0.8, dff: 0.0}}
  - {name: bowl1_to_catbowl, demo: {object: bowl1}, target: {object: catbowl}, trials: 10, seed: 5, paper: {sparsedff: 0.6, dff: 0.3}}
  - {name: bowl1_to_mug, demo: {object: bowl1}, target: {object: mug}, trials: 10, seed: 6, paper: {sparsedff: 0.8, dff: 0.0}}
  - {name: bowl1_to_floating_mug, demo: {object: bowl1}, target: {object: floating_mug}, trials: 10, seed: 7, paper: {sparsedff: 0.4, dff: 0.2}}
  - {name: bowl1_to_beer_barrel, demo: {object: bowl1}, target: {object: beer_barrel}, trials: 10, seed: 8, paper: {sparsedff: 0.9, dff: 0.1}}
