"""torch_threads sets and restores PyTorch's intra-op thread count."""

from __future__ import annotations

import pytest
import torch

from sparsedff.field import torch_threads


def test_sets_and_restores():
    before = torch.get_num_threads()
    with torch_threads(1) as n:
        assert n == 1 and torch.get_num_threads() == 1
        with torch_threads(2):
            assert torch.get_num_threads() == 2
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before


def test_restores_after_an_exception():
    before = torch.get_num_threads()
    with pytest.raises(RuntimeError), torch_threads(1):
        raise RuntimeError("boom")
    assert torch.get_num_threads() == before


def test_none_leaves_the_setting_and_bad_counts_fail():
    before = torch.get_num_threads()
    with torch_threads(None) as n:
        assert n == before == torch.get_num_threads()
    with pytest.raises(ValueError), torch_threads(0):
        pass
    assert torch.get_num_threads() == before


# ------------------------------------------------------------------ blas_threads


def test_blas_threads_scopes_openblas():
    from threadpoolctl import threadpool_info

    from sparsedff.field.threads import blas_threads

    def blas_counts() -> list[int]:
        return [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]

    before = blas_counts()
    with blas_threads(1) as n:
        assert n == 1 and all(c == 1 for c in blas_counts())
    assert blas_counts() == before
    with pytest.raises(ValueError), blas_threads(0):
        pass


# --------------------------------------------------------------- AdaptiveThreads


class FakeWork:
    """Steps whose duration depends on the thread count and on the step: ``cost(step, n)``
    seconds on a fake clock, so that the chooser's decisions are exact."""

    def __init__(self, cost):
        self.now = 0.0
        self.cost = cost
        self.step = 0

    def clock(self) -> float:
        return self.now

    def run(self, chooser, steps: int, changed_at: tuple[int, ...] = ()) -> list[int]:
        counts = []
        for _ in range(steps):
            if self.step in changed_at:
                chooser.changed()
            with chooser.step() as n:
                assert torch.get_num_threads() == n
                self.now += self.cost(self.step, n)
            counts.append(n)
            self.step += 1
        return counts


def chooser(work: FakeWork, **kw):
    from sparsedff.field.threads import AdaptiveThreads

    return AdaptiveThreads(most=2, clock=work.clock, **kw)


def idle(step: int, n: int) -> float:
    return 0.010 if n == 2 else 0.016  # two threads 1.6× faster


def loaded(step: int, n: int) -> float:
    return 0.080 if n == 2 else 0.020  # two threads 4× slower


def test_an_idle_machine_runs_on_two_threads_after_a_short_probe():
    work = FakeWork(idle)
    c = chooser(work)
    counts = work.run(c, 300)
    # warm-up and the first measurement on one thread, then two; later probes of one thread
    # last probe_steps steps each
    assert counts[:4] == [1, 1, 1, 1] and counts[4:7] == [2, 2, 2]
    assert c.steps[2] >= 280 and c.steps[1] + c.steps[2] == 300
    assert c.current == 2


def test_a_busy_machine_runs_on_one_thread_and_probes_two_once_per_interval():
    work = FakeWork(loaded)
    c = chooser(work)
    counts = work.run(c, 300)
    twos = [i for i, n in enumerate(counts) if n == 2]
    # each probe of two threads stops after its first (slow) step; the intervals double
    assert len(twos) <= 5
    assert all(b - a >= 16 for a, b in zip(twos, twos[1:]))
    assert c.current == 1


def test_load_that_arrives_switches_to_one_thread_at_the_next_step():
    work = FakeWork(lambda step, n: idle(step, n) if step < 100 else loaded(step, n))
    c = chooser(work)
    counts = work.run(c, 200)
    assert counts[99] == 2
    assert counts[100] == 2 and all(n == 1 for n in counts[101:117])


def test_load_that_leaves_is_noticed_within_the_longest_interval():
    work = FakeWork(lambda step, n: loaded(step, n) if step < 100 else idle(step, n))
    c = chooser(work, max_interval=64)
    counts = work.run(c, 300)
    assert counts[99] == 1
    first_two_after = next(i for i in range(100, 300) if counts[i] == 2)
    assert first_two_after <= 100 + 64 + 2 * 3
    after = counts[first_two_after:]
    assert after.count(2) >= 0.9 * len(after)  # then two threads but for the probes of one


def test_a_tie_goes_to_one_thread():
    work = FakeWork(lambda step, n: 0.0095 if n == 2 else 0.010)  # two only 5 % faster
    c = chooser(work)
    work.run(c, 100)
    assert c.current == 1 and c.steps[2] <= 10


def test_cheaper_steps_on_two_threads_measure_again_after_changed():
    # two threads win on big steps (before step 50) and lose on small ones (halving)
    work = FakeWork(lambda step, n: idle(step, n) if step < 50 else (0.003 if n == 2 else 0.002))
    c = chooser(work)
    counts = work.run(c, 60, changed_at=(50,))
    assert counts[49] == 2 and counts[50:53] == [2, 2, 2] and counts[53:56] == [1, 1, 1]
    assert c.current == 1


def test_a_fixed_count_and_a_single_thread_never_probe():
    work = FakeWork(loaded)
    fixed = chooser(work, adapt=False)
    assert set(work.run(fixed, 50)) == {2}
    from sparsedff.field.threads import AdaptiveThreads

    one = AdaptiveThreads(most=1, clock=work.clock)
    assert set(work.run(one, 50)) == {1}
    with pytest.raises(ValueError):
        AdaptiveThreads(most=0)


def test_the_thread_counts_are_restored_after_each_step():
    from sparsedff.field.threads import kdtree_threads

    before = torch.get_num_threads()
    with kdtree_threads(None) as kd_before:
        pass
    work = FakeWork(idle)
    work.run(chooser(work), 20)
    assert torch.get_num_threads() == before
    with kdtree_threads(None) as kd_after:
        assert kd_after == kd_before
