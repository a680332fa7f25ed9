"""CUDA-Graph capture of the flow denoising step (report §2.3).

The denoising step is memory bound: on a GPU its kernels finish faster than the CPU can launch
them, so the launch gaps dominate. Every step has the same shapes once the prefix is encoded, so
one Action-expert pass over the cached prefix keys/values is captured as a CUDA graph and replayed
for each of the ``num_steps`` Euler steps. A graph is kept per (batch size, prefix length); a new
prompt length captures a new one. On a machine without CUDA nothing here is used.
"""

from __future__ import annotations

from collections import OrderedDict

import torch

from policy.batch import Batch
from policy.errors import PolicyError
from policy.model.denoise import DenoiseInputs, denoise_step, sample_cached

WARMUP_STEPS = 3  # eager runs on a side stream before capture, as torch.cuda.graphs recommends


def cuda_graphs_available() -> bool:
    return torch.cuda.is_available()


class StaticDenoiser:
    """:func:`policy.model.denoise.denoise_step` over static input buffers: ``load`` refills them in
    place and each call copies ``x``/``tau`` in before running the step. Eager here; the graphed
    subclass replays a capture of the very same step."""

    def __init__(self, model, inputs: DenoiseInputs) -> None:
        self.model = model
        self.inputs = inputs.clone()
        batch_size, action_dim = inputs.dof_mask.shape
        shape = (batch_size, inputs.positions.shape[-1], action_dim)  # (B, H, A)
        device = inputs.positions.device
        self.x = torch.zeros(shape, device=device, dtype=torch.float32)
        self.tau = torch.zeros(batch_size, device=device, dtype=torch.float32)

    def _step(self) -> torch.Tensor:
        return denoise_step(self.model, self.inputs, self.x, self.tau)

    def load(self, inputs: DenoiseInputs) -> None:
        self.inputs.copy_(inputs)

    def _run(self) -> torch.Tensor:
        return self._step()

    def __call__(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        self.x.copy_(x)
        self.tau.copy_(tau)
        return self._run()


class GraphedDenoiser(StaticDenoiser):
    """One captured denoising step; inputs are copied into static buffers before each replay."""

    def __init__(self, model, inputs: DenoiseInputs) -> None:
        device = inputs.positions.device
        if device.type != "cuda":
            raise PolicyError(f"CUDA graphs need a CUDA model; this one is on {device}")
        super().__init__(model, inputs)
        side = torch.cuda.Stream()
        side.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(side):
            for _ in range(WARMUP_STEPS):
                self._step()
        torch.cuda.current_stream().wait_stream(side)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph):
            self.out = self._step()

    def _run(self) -> torch.Tensor:
        self.graph.replay()
        return self.out.clone()  # the next replay overwrites ``out``


class GraphedSampler:
    """``model.sample_actions`` with the cached prefix and a captured denoising step.

    ``denoiser`` makes the step of a new (batch size, prefix length); :class:`StaticDenoiser` runs
    the same bookkeeping without CUDA (tests).
    """

    def __init__(self, model, max_graphs: int = 4, denoiser: type[StaticDenoiser] = GraphedDenoiser) -> None:
        self.model = model
        self.max_graphs = max_graphs
        self.denoiser = denoiser
        self.graphs: OrderedDict[tuple[int, int], StaticDenoiser] = OrderedDict()

    def _step_for(self, key: tuple[int, int], inputs: DenoiseInputs) -> StaticDenoiser:
        step = self.graphs.get(key)
        if step is None:
            step = self.denoiser(self.model, inputs)
            self.graphs[key] = step
            while len(self.graphs) > self.max_graphs:
                self.graphs.popitem(last=False)
        else:
            self.graphs.move_to_end(key)
            step.load(inputs)
        return step

    @torch.no_grad()
    def sample(self, batch: Batch, num_steps: int, noise: torch.Tensor | None = None) -> torch.Tensor:
        key = (batch.batch_size, batch.input_ids.shape[1])
        return sample_cached(self.model, batch, num_steps, noise, make_step=lambda inputs: self._step_for(key, inputs))
