"""Adam for the update step: torch's fused kernel, called without torch.optim's per-step Python.

`torch.optim.Adam(fused=True).step()` spends longer in Python (collecting the parameters
that have a .grad, looking up their states, grouping every tensor by device and dtype)
than its kernel takes on a 256-256 network: about 400 us against 150 us per step on one
core. `FusedAdam` builds the tensor lists once and calls the same kernel with gradients
handed over directly (from `torch.autograd.grad`), so no .grad is ever stored or zeroed.

The state stays in a `torch.optim.Adam`, in torch's own layout, so checkpoints save and
load it as usual; after a `load_state_dict` the lists are rebuilt from the new state.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch


class FusedAdam:
    def __init__(self, params: Iterable[torch.nn.Parameter], lr: float, weight_decay: float = 0.0):
        self.params = list(params)
        self.optimizer = torch.optim.Adam(self.params, lr=lr, weight_decay=weight_decay, fused=True)
        for p in self.params:  # the state torch would create lazily at its first step
            self.optimizer.state[p] = {
                "step": torch.tensor(0.0, dtype=torch.float32, device=p.device),  # the fused kernel's device
                "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format),
            }
        self._bind()

    def _bind(self) -> None:
        self._bound_state = self.optimizer.state
        states = [self.optimizer.state[p] for p in self.params]
        self._steps = [s["step"] for s in states]
        self._exp_avgs = [s["exp_avg"] for s in states]
        self._exp_avg_sqs = [s["exp_avg_sq"] for s in states]

    def step(self, grads: Sequence[torch.Tensor]) -> None:
        """One Adam step of every parameter, with its gradient in `grads` (the same order)."""
        if self.optimizer.state is not self._bound_state:  # a checkpoint was loaded
            self._bind()
        group = self.optimizer.param_groups[0]
        beta1, beta2 = group["betas"]
        torch._foreach_add_(self._steps, 1)
        torch._fused_adam_(self.params, list(grads), self._exp_avgs, self._exp_avg_sqs, [], self._steps,
                           amsgrad=False, lr=group["lr"], beta1=beta1, beta2=beta2,
                           weight_decay=group["weight_decay"], eps=group["eps"], maximize=False)
