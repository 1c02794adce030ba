"""fast.jobs.shared_rows: equal rows stacked once, different rows never merged."""

from __future__ import annotations

import numpy as np

from jointlab.fast.jobs import shared_rows


def test_shared_rows_merges_equal_bytes_only():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((500, 3))
    b = a.copy()  # equal values, another object
    c = a.copy()
    c[250, 1] += 1e-12  # differs where a sketch of ~64 elements may not look
    d = a.copy()
    d[0, 0] = 0.0
    e = d.copy()
    e[0, 0] = -0.0  # equal as numbers, different bits: kept apart
    arrays = [a, b, a, c, d, e, e]
    stack, idx = shared_rows(arrays)
    assert idx.tolist() == [0, 0, 0, 1, 2, 3, 3]
    assert stack.shape == (4, 500, 3)
    for i, x in enumerate(arrays):
        assert stack[idx[i]].tobytes() == x.tobytes()


def test_shared_rows_one_array_and_many_distinct():
    a = np.arange(12.0).reshape(3, 4)
    stack, idx = shared_rows([a])
    assert idx.tolist() == [0] and np.array_equal(stack[0], a) and stack.flags.writeable
    rows = [np.full(1000, float(i)) for i in range(50)]
    stack, idx = shared_rows(rows + rows[::-1])
    assert idx.tolist() == list(range(50)) + list(range(49, -1, -1))
    assert all(np.array_equal(stack[idx[i]], r) for i, r in enumerate(rows + rows[::-1]))


def test_electric_torque_noise_is_the_plants_draws_in_order():
    import copy

    from jointlab.fast.electric import torque_noise
    from jointlab.plants.electric import ElectricArmar6

    plant = ElectricArmar6()
    assert plant._tau_noise > 0
    for seed in (None, 0, 7):
        plant.reset(0.1, 0.0, seed=seed)
        plant.step(0.3)  # a generator that has drawn already
        rng = copy.deepcopy(plant._rng)
        one = copy.deepcopy(plant._rng)
        before = plant._rng.bit_generator.state
        noise = torque_noise(plant, 777)
        assert plant._rng.bit_generator.state == before  # the plant's own not advanced
        one_by_one = plant._tau_noise * np.array([rng.standard_normal() for _ in range(777)])
        assert noise.tobytes() == one_by_one.tobytes()
        # a period of the plant draws one of them: its generator moves as one draw moves it
        plant.step(0.0)
        one.standard_normal()
        assert plant._rng.bit_generator.state == one.bit_generator.state
    plant.set_sensor_noise(tau_std=0.0)
    assert not np.any(torque_noise(plant, 5))


def test_kernel_input_reads_a_cached_array_in_place_and_keeps_it_read_only():
    from jointlab.fast.jobs import cached, kernel_input

    key = ("test_kernel_input", 17)
    a = cached(key, lambda: np.arange(17.0))
    assert not a.flags.writeable  # what a Log's column views cannot change
    with np.testing.assert_raises(ValueError):
        a[0] = 1.0
    k = kernel_input(a)
    assert k.flags.writeable and k.flags.c_contiguous and np.shares_memory(k, a)
    assert cached(key, lambda: np.zeros(17)) is a  # the same entry, its values kept
    w = np.ones(5)
    assert kernel_input(w) is w
    strided = np.arange(10.0)[::2]
    c = kernel_input(strided)
    assert c.flags.c_contiguous and not np.shares_memory(c, strided)
    assert np.array_equal(c, strided)
    ro = np.arange(4.0)
    ro.flags.writeable = False  # read-only and not the cache's: copied
    assert kernel_input(ro).flags.writeable and not np.shares_memory(kernel_input(ro), ro)
