"""A light, batch-invariant encoder for BERT mean-pooling sentence models (all-MiniLM-L6-v2).

Why it exists (measured on the 2-core host, 2026-12-24): ``import sentence_transformers`` takes
8.9 s of a process's start, for a 22M-parameter encoder that then embeds a sentence in a few ms.
Nearly all of it is ``transformers``' import (``torch._dynamo``, sympy, scipy, the lazy module
maps); ``from transformers.models.bert.modeling_bert import BertModel`` alone is 5.9 s after
torch. Every evaluation process (and each of its workers) paid it: the largest fixed cost of the
smoke DAG. This module runs the same checkpoint in numpy (``tokenizers`` for the WordPiece,
``safetensors.numpy`` for the weights, ``scipy.special.erf`` for the exact GELU): loading and the
first sentence take ~0.7 s, and a RAMP evaluation no longer imports torch at all (~2-3 s more).

What it computes is what :class:`sentence_transformers.SentenceTransformer` computes for the
checkpoint's modules (``Transformer`` -> ``Pooling(mean)`` -> ``Normalize``), with one
deliberate difference: every text is encoded **alone** (no padding), so a text's embedding is a
function of the text only. ``SentenceTransformer.encode`` pads each batch to its longest member,
which moves the low bits (up to ~2e-7 here) with whatever else was in the batch; numpy's BLAS
sums in another order than torch's, which moves them as much (~2e-7).
``tests/planning/test_sentence_encoder.py`` checks the result against SentenceTransformer to
1e-6 on single texts, the rankings it gives, and the batch- and thread-invariance to the byte.

Only checkpoints this can run faithfully are accepted (:func:`supports`): a ``BertModel`` with
absolute positions and GELU, mean pooling without prompt handling, then ``Normalize``. Anything
else (the ``paper`` profile's hub models) goes to SentenceTransformer
(:func:`pipelines.planning.retrieval.load_sentence_model`).

Example::

    >>> from pipelines.planning.sentence_encoder import MeanPoolingBert
    >>> from pipelines.models.tokenizer import minilm_path
    >>> enc = MeanPoolingBert.from_folder(minilm_path())
    >>> v = enc.encode(["put the red block in the bowl", "stack the blocks"])
    >>> v.shape, round(float((v[0] ** 2).sum()), 4)
    ((2, 384), 1.0)
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["MeanPoolingBert", "supports"]


def _read_json(path: Path) -> dict | list | None:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        return None


def supports(folder: str | Path) -> tuple[bool, str]:
    """Whether ``folder`` holds a checkpoint :class:`MeanPoolingBert` runs as SentenceTransformer
    would, and why not when it does not (the reason names the file and the field)."""
    folder = Path(folder)
    cfg = _read_json(folder / "config.json")
    if not isinstance(cfg, dict):
        return False, f"{folder / 'config.json'} is missing"
    checks = [
        (cfg.get("model_type") == "bert", f"model_type {cfg.get('model_type')!r}, not 'bert'"),
        (cfg.get("hidden_act") == "gelu", f"hidden_act {cfg.get('hidden_act')!r}, not 'gelu'"),
        (cfg.get("position_embedding_type", "absolute") == "absolute",
         f"position_embedding_type {cfg.get('position_embedding_type')!r}, not 'absolute'"),
        ((folder / "tokenizer.json").is_file(), "no tokenizer.json"),
        ((folder / "model.safetensors").is_file(), "no model.safetensors"),
    ]
    modules = _read_json(folder / "modules.json")
    kinds = [m.get("type", "").rsplit(".", 1)[-1] for m in modules] if isinstance(modules, list) else []
    checks.append((kinds == ["Transformer", "Pooling", "Normalize"],
                   f"modules.json lists {kinds}, not Transformer, Pooling, Normalize"))
    pool_path = next((folder / m["path"] / "config.json" for m in (modules or [])
                      if m.get("type", "").endswith("Pooling")), folder / "1_Pooling" / "config.json")
    pool = _read_json(pool_path) or {}
    modes = sorted(k for k, v in pool.items() if k.startswith("pooling_mode") and v)
    checks.append((modes == ["pooling_mode_mean_tokens"], f"{pool_path.name}: pooling modes {modes}, not mean only"))
    checks.append((pool.get("include_prompt", True) is True, "pooling excludes the prompt"))
    for ok, why in checks:
        if not ok:
            return False, why
    return True, ""


class MeanPoolingBert:
    """A BERT encoder + mean pooling + L2 normalisation, in inference mode on the CPU.

    ``encode(texts)`` has SentenceTransformer's signature for the keywords the project passes
    (``convert_to_numpy``, ``normalize_embeddings``, ``show_progress_bar``) and returns float32
    unit vectors, one row per text, each computed alone.
    """

    def __init__(self, weights: dict[str, np.ndarray], config: dict[str, Any], tokenizer: Any,
                 max_seq_length: int) -> None:
        from scipy.special import erf

        self._erf = erf
        self.w = {k: np.asarray(v, dtype=np.float32) if v.dtype.kind == "f" else v for k, v in weights.items()}
        self.config = config
        self.tokenizer = tokenizer
        self.max_seq_length = int(max_seq_length)
        self.heads = int(config["num_attention_heads"])
        self.layers = int(config["num_hidden_layers"])
        self.eps = float(config["layer_norm_eps"])
        self.dim = int(config["hidden_size"])
        if self.dim % self.heads:
            raise ValueError(f"hidden_size {self.dim} is not a multiple of num_attention_heads {self.heads}")

    @classmethod
    def from_folder(cls, folder: str | Path) -> MeanPoolingBert:
        """Load a SentenceTransformer folder; ``ValueError`` names what it cannot run faithfully."""
        from safetensors.numpy import load_file
        from tokenizers import Tokenizer

        folder = Path(folder)
        ok, why = supports(folder)
        if not ok:
            raise ValueError(f"{folder}: not a BERT mean-pooling sentence model this encoder runs ({why})")
        config = json.loads((folder / "config.json").read_text())
        st = _read_json(folder / "sentence_bert_config.json") or {}
        max_len = int(st.get("max_seq_length") or config.get("max_position_embeddings", 512))
        tok = Tokenizer.from_file(str(folder / "tokenizer.json"))
        tok.no_padding()
        tok.enable_truncation(max_len)
        return cls(load_file(str(folder / "model.safetensors")), config, tok, max_len)

    def _forward(self, ids: list[int]) -> np.ndarray:
        """One text's unit embedding (dim,), float32: the encoder, mean pooling, the Normalize module."""
        w, d, h = self.w, self.dim, self.heads
        hd, n = d // h, len(ids)

        def norm(x: np.ndarray, p: str) -> np.ndarray:  # LayerNorm (biased variance, as torch)
            m = x.mean(-1, keepdims=True)
            v = ((x - m) ** 2).mean(-1, keepdims=True)
            return (x - m) / np.sqrt(v + self.eps) * w[p + ".weight"] + w[p + ".bias"]

        def lin(x: np.ndarray, p: str) -> np.ndarray:
            return x @ w[p + ".weight"].T + w[p + ".bias"]

        x = (w["embeddings.word_embeddings.weight"][np.asarray(ids, dtype=np.int64)]
             + w["embeddings.token_type_embeddings.weight"][0] + w["embeddings.position_embeddings.weight"][:n])
        x = norm(x, "embeddings.LayerNorm")
        scale = np.float32(hd ** -0.5)
        for i in range(self.layers):
            p = f"encoder.layer.{i}."
            q, k, v = (lin(x, f"{p}attention.self.{m}").reshape(n, h, hd).transpose(1, 0, 2)
                       for m in ("query", "key", "value"))
            s = (q @ k.transpose(0, 2, 1)) * scale
            e = np.exp(s - s.max(-1, keepdims=True))
            a = ((e / e.sum(-1, keepdims=True)) @ v).transpose(1, 0, 2).reshape(n, d)
            x = norm(lin(a, p + "attention.output.dense") + x, p + "attention.output.LayerNorm")
            g = lin(x, p + "intermediate.dense")
            g = g * np.float32(0.5) * (np.float32(1.0) + self._erf(g * np.float32(0.5 ** 0.5)))  # exact GELU
            x = norm(lin(g, p + "output.dense") + x, p + "output.LayerNorm")
        m = x.mean(0)
        return (m / max(float(np.linalg.norm(m)), 1e-12)).astype(np.float32)

    def encode(self, texts: str | Sequence[str], convert_to_numpy: bool = True,
               normalize_embeddings: bool = False, show_progress_bar: bool = False, **_: Any) -> np.ndarray:
        """Embeddings, shape (len(texts), dim) (a 1-D vector for one ``str``), float32.

        Rows are unit length already (the checkpoint's Normalize module); ``normalize_embeddings``
        normalises once more, as SentenceTransformer does. ``convert_to_numpy`` is accepted for
        compatibility: the result is always a numpy array.
        """
        single = isinstance(texts, str)
        items = [texts] if single else list(texts)
        bad = [i for i, t in enumerate(items) if not isinstance(t, str)]
        if bad:
            raise TypeError(f"encode takes strings; item {bad[0]} is {type(items[bad[0]]).__name__}")
        from threadpoolctl import threadpool_limits

        out = np.zeros((len(items), self.dim), dtype=np.float32)
        # one BLAS thread: a multi-threaded OpenBLAS splits the products by the thread count, which moved the
        # low bits between OPENBLAS_NUM_THREADS=1 and 2 (the thread-count test); single-threaded, a text's
        # embedding is the same bytes on any core count of one machine
        with threadpool_limits(limits=1, user_api="blas"):
            for i, text in enumerate(items):
                v = self._forward(self.tokenizer.encode(text).ids)
                if normalize_embeddings:
                    v = v / max(float(np.linalg.norm(v)), 1e-12)
                out[i] = v
        return out[0] if single else out

    def get_sentence_embedding_dimension(self) -> int:
        """The embedding width (SentenceTransformer's name for it)."""
        return self.dim

    def __repr__(self) -> str:
        return (f"MeanPoolingBert(layers={self.layers}, dim={self.dim}, heads={self.heads}, "
                f"max_seq_length={self.max_seq_length})")


def _self_check() -> None:  # pragma: no cover - `python -m pipelines.planning.sentence_encoder`
    import time

    from pipelines.models.tokenizer import minilm_path

    t0 = time.time()
    enc = MeanPoolingBert.from_folder(minilm_path())
    v = enc.encode(["put the red block in the bowl"])
    print(f"{enc}: loaded and encoded in {time.time() - t0:.2f} s; norm {float(np.linalg.norm(v)):.4f}; "
          f"{math.prod(v.shape)} values")


if __name__ == "__main__":  # pragma: no cover
    _self_check()
