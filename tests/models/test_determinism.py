"""Training is reproducible on more than one CPU thread: no model's backward adds repeated indices with
``index_put_(accumulate=True)``.

That op is the backward of advanced indexing (``table[idx]``). On the CPU with more than one thread it
adds the values of a repeated index with atomic float adds in whatever order the threads run, so two
processes of one config (same commit, seed and thread count) train different weights: the reward, trained
on 2 threads, scored 91.7 and 89.8 in two runs of one config. Within one process the order changes too, but
only above the kernel's parallel grain, which the tiny test models stay below; so the tests below look at
the ops themselves (a dispatch mode over the backward), which does not depend on sizes, and one test shows
the kernel's order changing at a real size, so that the check is known to matter.
"""

from __future__ import annotations

import hashlib

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

from pipelines.models.actor import ActorConfig, ActorNet
from pipelines.models.captioner import grid_embedding
from pipelines.models.vision import VisionEncoder, dense_loss
from tests.models import test_actor, test_captioner, test_gcmp, test_reward, test_vision


class RepeatedAccumulation(TorchDispatchMode):
    """Records every ``index_put`` with ``accumulate=True`` whose indices repeat (order-dependent sums)."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple[str, tuple[int, ...]]] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = str(func)
        if "index_put" in name:
            accumulate = kwargs.get("accumulate", args[3] if len(args) > 3 else False)
            indices = [i for i in args[1] if i is not None]
            if accumulate and indices:
                flat = torch.stack(torch.broadcast_tensors(*indices), -1).reshape(-1, len(indices))
                if len(torch.unique(flat, dim=0)) < len(flat):
                    self.calls.append((name, tuple(args[2].shape)))
        return func(*args, **kwargs)


def _repeated_accumulations(loss: torch.Tensor) -> list[tuple[str, tuple[int, ...]]]:
    with RepeatedAccumulation() as mode:
        loss.backward()
    return mode.calls


def _loss(out):
    return out[0] if isinstance(out, tuple) else out


def test_the_check_sees_a_gather_by_advanced_indexing():
    row = torch.randn(4, 8, requires_grad=True)
    idx = torch.tensor([[0, 1, 1, 3]])
    assert _repeated_accumulations(row[idx].sum()) != []          # repeated rows: flagged
    row.grad = None
    assert _repeated_accumulations(row[torch.tensor([0, 2])].sum()) == []   # distinct rows: order-free
    row.grad = None
    assert _repeated_accumulations(grid_embedding(idx, 2, row, row).sum()) == []


def _reward():
    m = test_reward.tiny_model()
    return _loss(m.loss(test_reward._batch(m)))


def _captioner():
    m = test_captioner.tiny_model()
    return _loss(m.loss(test_captioner._batch(m)))


def _gcmp():
    m = test_gcmp.tiny_model()
    return _loss(m.loss(test_gcmp._batch(m)))


def _vision():
    torch.manual_seed(0)
    enc = VisionEncoder(test_vision._cfg())
    logits = enc.dense_logits(enc(torch.rand(2, 3, 128, 256)))
    t = {"shape": torch.randint(0, 3, (2, 512)), "colour": torch.randint(0, 3, (2, 512)),
         "object": -torch.ones(2, 512, dtype=torch.long), "box": torch.full((2, 512, 4), float("nan"))}
    return dense_loss(logits, t)[0]


def _actor():
    torch.manual_seed(0)
    net = ActorNet(ActorConfig(**test_actor.TINY))
    uv = torch.tensor([[5.0, 5.0], [65.0, 33.0], [120.0, 60.0]])
    batch = {"images": torch.rand(3, 3, *test_actor.IMAGE), "lang": torch.randn(3, 384), "pick_uv": uv,
             "place_uv": uv.flip(0), "rotation_bin": torch.tensor([0, 1, 2]), "turn": torch.tensor([True, False, True])}
    return net.loss(batch)[0]


@pytest.mark.parametrize("loss_fn", [_reward, _captioner, _gcmp, _vision, _actor],
                         ids=["reward", "captioner", "gcmp", "vision", "actor"])
def test_no_backward_sums_in_thread_order(loss_fn):
    assert _repeated_accumulations(loss_fn()) == []


def test_grid_embedding_gradients_are_the_same_bytes_on_two_threads_where_indexing_is_not():
    """At a real size (a batch of 64 x 32 selected cells, width 128) the indexing backward's sums move."""
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        g = torch.Generator().manual_seed(0)
        row, col = (torch.randn(n, 128, generator=g).requires_grad_() for n in (8, 16))
        idx = torch.randint(0, 128, (64, 32), generator=g)
        up = torch.randn(64, 32, 128, generator=g)

        def grads(embed) -> str:
            row.grad = col.grad = None
            (embed() * up).sum().backward()
            return hashlib.md5(row.grad.numpy().tobytes() + col.grad.numpy().tobytes()).hexdigest()

        fixed = {grads(lambda: grid_embedding(idx, 16, row, col)) for _ in range(20)}
        assert len(fixed) == 1
        if torch.get_num_threads() < 2:
            pytest.skip("torch runs on one thread here: the indexing kernel cannot race")
        racing = {grads(lambda: row[idx // 16] + col[idx % 16]) for _ in range(20)}
        if len(racing) == 1:  # the premise (measured here: 50 results in 50 runs) is a property of torch's kernel
            pytest.skip("advanced indexing's backward gave one result in 20 runs on this host and torch")
    finally:
        torch.set_num_threads(threads)
