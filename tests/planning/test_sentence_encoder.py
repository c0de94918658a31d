"""The light sentence encoder against SentenceTransformer on the bundled all-MiniLM-L6-v2."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from pipelines.models.tokenizer import minilm_path
from pipelines.planning.retrieval import embed, load_sentence_model
from pipelines.planning.sentence_encoder import MeanPoolingBert, supports

TEXTS = [
    "put the red block in the bowl",
    "  Stack the blue swirl L-shaped block on the yellow container.  ",
    "a",
    "",
    "Put THE heart into the pan; then restore it!",
    "rotate the green paisley letter G by 120 degrees " * 40,  # > 256 tokens: truncated
    "Rearrange to this {scene} and then restore.",
    "move the disk from peg 1 to peg 3",
]


@pytest.fixture(scope="module")
def light():
    return MeanPoolingBert.from_folder(minilm_path())


@pytest.fixture(scope="module")
def reference():
    from sentence_transformers import SentenceTransformer

    return SentenceTransformer(str(minilm_path()), device="cpu")


def test_matches_sentence_transformers_text_by_text(light, reference):
    ours = light.encode(TEXTS, normalize_embeddings=True)
    theirs = np.stack([reference.encode([t], convert_to_numpy=True, normalize_embeddings=True)[0] for t in TEXTS])
    assert ours.dtype == np.float32 and ours.shape == (len(TEXTS), 384)
    assert np.abs(ours - theirs).max() < 1e-6
    # the same tokens: the truncated text is cut at the checkpoint's 256, as SentenceTransformer cuts it
    assert len(light.tokenizer.encode(TEXTS[5]).ids) == 256 == reference.max_seq_length


def test_rankings_match_sentence_transformers_batched(light, reference):
    # SentenceTransformer pads its batches; the cosine rankings the retriever reads are the same
    docs = TEXTS[:5] + ["pick up the blocks and stack them", "sweep the piles into the zone"]
    q = ["place the crimson cube into the bowl", "stack blocks"]
    ours = embed(light, q) @ embed(light, docs).T
    theirs = embed(reference, q) @ embed(reference, docs).T
    assert np.abs(ours - theirs).max() < 1e-6
    assert (np.argsort(-ours, axis=1) == np.argsort(-theirs, axis=1)).all()


def test_an_embedding_depends_on_its_text_only(light):
    alone = light.encode(["put the red block in the bowl"])
    for batch in (TEXTS, TEXTS[::-1], ["a much longer sentence that would set the padding length"] + TEXTS):
        got = light.encode(batch)[batch.index("put the red block in the bowl")]
        assert got.tobytes() == alone[0].tobytes()


def test_an_embedding_does_not_depend_on_the_blas_thread_count(light):
    import subprocess
    import sys

    code = ("import sys; from pipelines.planning.sentence_encoder import MeanPoolingBert; "
            "from pipelines.models.tokenizer import minilm_path; "
            f"sys.stdout.write(MeanPoolingBert.from_folder(minilm_path()).encode({TEXTS!r}).tobytes().hex())")
    out = {}
    for threads in ("1", "2"):
        env = {**__import__("os").environ, "OPENBLAS_NUM_THREADS": threads, "OMP_NUM_THREADS": threads}
        out[threads] = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                                      check=True).stdout
    assert out["1"] == out["2"] == light.encode(TEXTS).tobytes().hex()


def test_single_string_and_bad_items(light):
    v = light.encode("stack the blocks")
    assert v.shape == (384,) and abs(float(np.linalg.norm(v)) - 1.0) < 1e-6
    with pytest.raises(TypeError, match="item 1 is int"):
        light.encode(["ok", 3])


@pytest.mark.parametrize("edit, why", [
    (lambda d: _json(d / "config.json", hidden_act="relu"), "hidden_act 'relu'"),
    (lambda d: _json(d / "config.json", model_type="roberta"), "model_type 'roberta'"),
    (lambda d: _json(d / "1_Pooling" / "config.json", pooling_mode_mean_tokens=False,
                     pooling_mode_cls_token=True), "pooling modes"),
    (lambda d: (d / "modules.json").write_text(json.dumps(json.loads((d / "modules.json").read_text())[:2])),
     "not Transformer, Pooling, Normalize"),
    (lambda d: (d / "tokenizer.json").unlink(), "no tokenizer.json"),
])
def test_refuses_checkpoints_it_cannot_run_faithfully(tmp_path, edit, why):
    folder = tmp_path / "model"
    shutil.copytree(minilm_path(), folder, ignore=shutil.ignore_patterns("model.safetensors"))
    (folder / "model.safetensors").symlink_to(minilm_path() / "model.safetensors")
    assert supports(folder) == (True, "")
    edit(folder)
    ok, reason = supports(folder)
    assert not ok and why in reason
    with pytest.raises(ValueError, match="not a BERT mean-pooling"):
        MeanPoolingBert.from_folder(folder)


def _json(path, **changes):
    path.write_text(json.dumps({**json.loads(path.read_text()), **changes}))


def test_load_sentence_model_backends(monkeypatch):
    assert isinstance(load_sentence_model("cpu"), MeanPoolingBert)
    assert isinstance(load_sentence_model("cpu", "light"), MeanPoolingBert)
    with pytest.raises(ValueError, match="expected one of"):
        load_sentence_model("cpu", "onnx")
    monkeypatch.setenv("PIPELINES_SENTENCE_BACKEND", "nope")
    load_sentence_model.cache_clear()
    try:
        with pytest.raises(ValueError, match="PIPELINES_SENTENCE_BACKEND"):
            load_sentence_model("cpu")
    finally:
        load_sentence_model.cache_clear()
