# The paper's Table 2 (deformable plush toys; here articulated toys re-posed in every trial).
# `paper:` holds the real-robot success rates of SparseDFF and of the naive DFF (10 trials each;
# Wang et al., ICLR 2024, Table 2). Run: sparsedff bench run --suite paper-deformable --out runs/paper-deformable
suite: paper-deformable
tasks:
  - {name: monkey_to_monkey, demo: {object: monkey}, target: {object: monkey}, trials: 10, seed: 10, paper: {sparsedff: 1.0, dff: 0.9}}
  - {name: monkey_to_monkey_scene, demo: {object: monkey}, target: {object: monkey_scene}, trials: 10, seed: 11, paper: {sparsedff: 1.0, dff: 0.4}}
  - {name: monkey_to_small_bear, demo: {object: monkey}, target: {object: small_bear}, trials: 10, seed: 12, paper: {sparsedff: 0.6, dff: 0.0}}
  - {name: big_bear_to_big_bear, demo: {object: big_bear}, target: {object: big_bear}, trials: 10, seed: 13, paper: {sparsedff: 0.8, dff: 0.2}}
  - {name: small_bear_to_small_bear, demo: {object: small_bear}, target: {object: small_bear}, trials: 10, seed: 14, paper: {sparsedff: 0.9, dff: 0.9}}
  - {name: small_bear_to_monkey, demo: {object: small_bear}, target: {object: monkey}, trials: 10, seed: 15, paper: {sparsedff: 0.5, dff: 0.0}}
