"""Episodic memory: capacity, probabilities, plan == per-sample offers, seeding, state."""

import numpy as np
import pytest

from pemj.common.config import MemoryConfig
from pemj.learning.memory import EpisodicMemory


def _fill(memory, n_moves, samples):
    for move in range(n_moves):
        for index, slot in memory.plan(samples):
            memory.write(slot, np.array([move, index], float), np.full(32, move, np.float32))


def test_never_exceeds_capacity_and_fills_at_the_offer_probability():
    memory = EpisodicMemory(MemoryConfig(), np.random.default_rng(0))
    _fill(memory, 50, 400)  # 20,000 offers → about 200 entries
    assert 150 < len(memory) < 250
    _fill(memory, 500, 400)
    assert len(memory) == 1000 and memory.full
    assert memory.motor.shape == (1000, 2) and memory.codes.shape == (1000, 32)
    assert memory.codes.dtype == np.float32


def test_replacement_rate_once_full():
    memory = EpisodicMemory(MemoryConfig(capacity=50), np.random.default_rng(1))
    _fill(memory, 20, 500)
    assert memory.full
    replaced = sum(len(memory.plan(1000)) for _ in range(20))
    assert 150 < replaced < 250  # 20,000 offers at p = 0.01


def test_plan_consumes_the_same_draws_as_offers_one_by_one():
    config = MemoryConfig(capacity=30, offer_probability=0.2)
    planned = EpisodicMemory(config, np.random.default_rng(5))
    offered = EpisodicMemory(config, np.random.default_rng(5))
    for move in range(12):
        n = 17 + move
        for index, slot in planned.plan(n):
            planned.write(slot, np.array([move, index], float), np.zeros(32))
        for index in range(n):
            offered.offer(np.array([move, index], float), np.zeros(32))
    assert np.array_equal(planned.motor, offered.motor)
    assert planned.rng.random() == offered.rng.random()


def test_same_seed_same_memory_other_seed_differs():
    runs = []
    for seed in (3, 3, 4):
        memory = EpisodicMemory(MemoryConfig(), np.random.default_rng(seed))
        _fill(memory, 300, 400)
        runs.append(memory.motor.copy())
    assert np.array_equal(runs[0], runs[1]) and not np.array_equal(runs[0], runs[2])


def test_state_restore_round_trip():
    memory = EpisodicMemory(MemoryConfig(capacity=40), np.random.default_rng(2))
    _fill(memory, 10, 300)
    state = memory.state()
    other = EpisodicMemory(MemoryConfig(capacity=40), np.random.default_rng(77))
    other.restore(state)
    assert len(other) == len(memory) and np.array_equal(other.codes, memory.codes)
    assert memory.plan(500) == other.plan(500)


def test_write_refuses_unplanned_slots():
    memory = EpisodicMemory(MemoryConfig(), np.random.default_rng(0))
    with pytest.raises(IndexError):
        memory.write(0, np.zeros(2), np.zeros(32))
