"""A preallocated ring buffer of transitions (s, a, r, s', terminated).

Storage is torch tensors whose numpy views take writes without a copy, and sampling
gathers into preallocated batch tensors, so a training step allocates nothing.
Only `terminated` stops bootstrapping: a time-limit truncation is stored as a
normal transition whose next state is still valued.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class ReplaySample(NamedTuple):
    """A batch of transitions, one row per transition (as Stable-Baselines3's ReplayBufferSamples)."""

    obs: torch.Tensor         # (batch, obs_dim)
    actions: torch.Tensor     # (batch, act_dim), in [-1, 1]
    rewards: torch.Tensor     # (batch,)
    next_obs: torch.Tensor    # (batch, obs_dim)
    terminated: torch.Tensor  # (batch,), 1.0 where the next state is terminal (no bootstrap)


class ReplayBuffer:
    def __init__(self, obs_dim: int, act_dim: int, capacity: int, batch_size: int, seed: int = 0,
                 device: torch.device = torch.device("cpu")):
        """`device`: where each sample goes (the learner's); the storage stays in host memory, where
        the env's transitions are written without a copy."""
        if capacity < 1 or batch_size < 1:
            raise ValueError("capacity and batch_size must be positive")
        self.capacity = capacity
        self.batch_size = batch_size
        self.obs = torch.zeros((capacity, obs_dim), dtype=torch.float32)
        self.actions = torch.zeros((capacity, act_dim), dtype=torch.float32)
        self.rewards = torch.zeros(capacity, dtype=torch.float32)
        self.next_obs = torch.zeros((capacity, obs_dim), dtype=torch.float32)
        self.terminated = torch.zeros(capacity, dtype=torch.float32)
        self._views = [t.numpy() for t in (self.obs, self.actions, self.rewards, self.next_obs, self.terminated)]
        on_host = device.type == "cpu"
        # A GPU's sample is gathered into pinned host memory, then copied over. The copy waits for
        # itself: the next sample() overwrites the same host tensors, which an asynchronous copy
        # still in flight would read.
        self._gathered = ReplaySample(*(torch.empty((batch_size, *t.shape[1:]), dtype=t.dtype, pin_memory=not on_host)
                                        for t in self._storage))
        self._batch = self._gathered if on_host else ReplaySample(*(torch.empty_like(t, device=device)
                                                                    for t in self._gathered))
        self._index = torch.empty(batch_size, dtype=torch.int64)
        self._generator = torch.Generator().manual_seed(seed)
        self.position = 0
        self.size = 0

    @property
    def _storage(self) -> tuple[torch.Tensor, ...]:
        return (self.obs, self.actions, self.rewards, self.next_obs, self.terminated)

    def __len__(self) -> int:
        return self.size

    def add(self, obs, action, reward: float, next_obs, terminated: bool) -> None:
        i = self.position
        obs_v, act_v, rew_v, next_v, term_v = self._views
        obs_v[i] = obs
        act_v[i] = action
        rew_v[i] = reward
        next_v[i] = next_obs
        term_v[i] = terminated
        self.position = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def add_batch(self, obs, actions, rewards, next_obs, terminated) -> None:
        """Append many transitions at once (arrays with a leading batch axis)."""
        n = len(rewards)
        start = self.position
        if n > self.capacity:  # only the newest `capacity` survive, where single adds would put them
            skipped = n - self.capacity
            obs, actions, rewards, next_obs, terminated = (
                x[skipped:] for x in (obs, actions, rewards, next_obs, terminated)
            )
            start = (start + skipped) % self.capacity
        idx = (start + np.arange(len(rewards))) % self.capacity
        for view, values in zip(self._views, (obs, actions, rewards, next_obs, terminated)):
            view[idx] = values
        self.position = int((self.position + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self) -> ReplaySample:
        """A uniform batch of transitions.

        The tensors are reused by the next call: consume them before sampling again.
        """
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        torch.randint(0, self.size, (self.batch_size,), generator=self._generator, out=self._index)
        for source, out in zip(self._storage, self._gathered):
            torch.index_select(source, 0, self._index, out=out)
        if self._batch is not self._gathered:
            for gathered, on_device in zip(self._gathered, self._batch):
                on_device.copy_(gathered)
        return self._batch
