"""Codebase parsing, instruction rewriting, coarse scorers, RAMP retrieval and its CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipelines import retrieve as retrieve_cli
from pipelines.planning.codebase import load_codebase, manifest, parse_program, program_code, program_document
from pipelines.planning.retrieval import (
    SCORERS,
    Hit,
    RetrievalConfig,
    Retriever,
    SbertScorer,
    load_sentence_model,
    make_scorer,
    measure_latency,
    order_for_prompt,
    random_baseline,
)
from pipelines.planning.rewriter import OfflineRewriter, Vocabulary, normalize_placeholders

FIXTURES = Path(__file__).parent / "fixtures" / "codebase"

# (instruction, program that must rank first)
QUERIES = [
    ("Put the red swirl block into the blue bowl.", "pick_place"),
    ("Rotate the green heart 120 degrees.", "rotate_object"),
    ("Sweep any two dice into the square without exceeding the line.", "sweep_into_region"),
    ("Put all objects with the same texture as the yellow pan into it.", "same_texture"),
    ("Rearrange to this <scene>.", "rearrange_scene"),
    ("Restore the objects to their original positions in this scene.", "restore_scene"),
]

VOCAB = Vocabulary(
    shapes=["block", "bowl", "heart", "pan", "L-shaped block", "dice", "square", "line"],
    textures=["red", "blue", "green", "yellow", "red swirl", "polka dot"],
)


@pytest.fixture(scope="module")
def programs():
    return load_codebase(FIXTURES)


@pytest.fixture(scope="module")
def sentence_model():
    # The bundled MiniLM, loaded once for the whole module (a few seconds).
    return load_sentence_model("cpu")


@pytest.fixture(scope="module")
def docs(programs):
    return [program_document(p) for p in programs]


# ---------------------------------------------------------------------------- codebase


def test_load_codebase_parses_fixture(programs):
    assert [p.id for p in programs] == sorted(p.id for p in programs)
    assert len(programs) == 6
    pick = next(p for p in programs if p.id == "pick_place")
    assert pick.instruction == "Put the {dragged} into the {base}."
    assert pick.annotation.startswith("Pick up the dragged block")
    assert pick.tasks == ["visual_manipulation", "novel_noun"]
    assert pick.source == (FIXTURES / "pick_place.py").read_text()
    assert len(pick.content_hash) == 64
    assert next(p for p in programs if p.id == "restore_scene").tasks == []


def test_manifest_and_program_code(programs):
    m = manifest(programs)
    assert m["n_programs"] == 6 and len(m["hash"]) == 64
    assert [r["id"] for r in m["programs"]] == [p.id for p in programs]
    json.dumps(m)
    code = program_code(next(p for p in programs if p.id == "same_texture"))
    assert "def main" in code and "texture_of(obj) == texture_of(base)" in code
    assert "INSTRUCTION" not in code and "TASKS" not in code and '"""' not in code


@pytest.mark.parametrize(
    ("text", "missing"),
    [
        ('INSTRUCTION = "x"\nTASKS = []\ndef main():\n    pass\n', "docstring"),
        ('"""Doc."""\nTASKS = []\ndef main():\n    pass\n', "INSTRUCTION"),
        ('"""Doc."""\nINSTRUCTION = "x"\ndef main():\n    pass\n', "TASKS"),
        ('"""Doc."""\nINSTRUCTION = "x"\nTASKS = [1]\ndef main():\n    pass\n', "TASKS"),
        ('"""Doc."""\nINSTRUCTION = "x"\nTASKS = []\n', "main"),
        ('"""Doc."""\nINSTRUCTION = "x"\nTASKS = [\ndef main(:\n', "syntax error"),
    ],
)
def test_malformed_program_names_file_and_problem(tmp_path, text, missing):
    path = tmp_path / "broken_prog.py"
    path.write_text(text)
    with pytest.raises(ValueError, match=missing) as info:
        parse_program(path)
    assert "broken_prog.py" in str(info.value)


def test_load_codebase_errors(tmp_path):
    with pytest.raises(ValueError, match="no program"):
        load_codebase(tmp_path)
    with pytest.raises(FileNotFoundError):
        load_codebase(tmp_path / "absent")


def test_program_document_fields(programs):
    p = programs[0]
    assert program_document(p, ["annotation"]) == p.annotation
    assert "{" not in program_document(p)
    with pytest.raises(ValueError, match="unknown document field"):
        program_document(p, ["nope"])


# ---------------------------------------------------------------------------- rewriter


@pytest.mark.parametrize(
    ("instruction", "template"),
    [
        ("Put the red swirl block into the blue bowl.", "Put the {object1} into the {object2}."),
        ("Put the {dragged} into the {base}.", "Put the {object1} into the {object2}."),
        ("Rotate the green L-shaped block 120 degrees.", "Rotate the {object1} 120 degrees."),
        ("PUT THE Red  Swirl BLOCK into the bowl.", "PUT THE {object1} into the {object2}."),
        ("Rearrange to this <scene> then put the {dragged} into it.",
         "Rearrange to this {scene} then put the {object1} into it."),
        ("Put the red block on the pan, then put the red block in the bowl.",
         "Put the {object1} on the {object2}, then put the {object1} in the {object3}."),
        ("Stack the blocks.", "Stack the {object1}."),
        ("Move the blockade.", "Move the blockade."),  # no partial-word matches
    ],
)
def test_offline_rewriter(instruction, template):
    assert OfflineRewriter(VOCAB).rewrite(instruction) == template


def test_a_generic_noun_alone_is_not_an_object_span():
    """'objects' names no object unless a texture or shape word comes with it; masking it had made
    "Rearrange objects to this setup: ..." rank 'put the {object1} ... and put it back' first."""
    from pipelines.planning.rewriter import suite_vocabulary

    r = OfflineRewriter(suite_vocabulary())
    assert r.rewrite("Rearrange objects to this setup: the dark purple flower at (0.33, -0.40), and then "
                     "restore.") == "Rearrange objects to this setup: the {object1} at (0.33, -0.40), and then restore."
    assert r.rewrite("Put all objects with the same texture as {base} into it.") == \
        "Put all objects with the same texture as {object1} into it."
    assert r.rewrite("Put the red object into the bowl.") == "Put the {object1} into the {object2}."
    assert r.rewrite_spans("Put the red objects into the bowl.").slots["object1"] == "red objects"


def test_the_suites_rearrange_then_restore_prompt_retrieves_its_program(sentence_model):
    from pipelines.planning.rewriter import suite_vocabulary

    retriever = Retriever(load_codebase(Path(__file__).parents[2] / "codebase"), RetrievalConfig(),
                          sentence_model=sentence_model, rewriter=OfflineRewriter(suite_vocabulary()))
    hits = sorted(retriever.retrieve("Rearrange objects to this setup: the red and yellow stripe pentagon at "
                                     "(0.48, 0.19), the gray flower at (0.69, 0.02), and then restore."),
                  key=lambda h: h.rank)
    assert hits[0].program_id == "rearrange_then_restore"


def test_rewriter_spans_and_placeholder_normalisation():
    result = OfflineRewriter(VOCAB).rewrite_spans("Put the red swirl block into the {base}.")
    assert result.slots == {"object1": "red swirl block", "object2": "{base}"}
    assert normalize_placeholders("Rotate the {dragged} {angle_in_degree} degrees.") == (
        "Rotate the {object1} {object2} degrees."
    )


# ---------------------------------------------------------------------------- scorers


@pytest.fixture(scope="module")
def fitted(docs, sentence_model):
    out = {}
    for method in SCORERS:
        kw = {"model": sentence_model} if method == "sbert" else {}
        out[method] = make_scorer(method, **kw).fit(docs)
    return out


@pytest.mark.parametrize("method", list(SCORERS))
@pytest.mark.parametrize(("query", "expected"), QUERIES)
def test_scorer_top1(fitted, programs, method, query, expected):
    scores = fitted[method].score(query)
    assert scores.shape == (len(programs),)
    assert programs[int(np.argmax(scores))].id == expected


def test_bm25_normalised_and_oov(fitted):
    scores = fitted["bm25"].score("Put the red swirl block into the blue bowl.")
    assert scores.max() == pytest.approx(1.0) and scores.min() >= 0.0
    assert not fitted["bm25"].score("zzz qqq").any()
    assert not fitted["tfidf"].score("zzz qqq").any()


def test_make_scorer_unknown():
    with pytest.raises(ValueError, match="tfidf, bm25, sbert"):
        make_scorer("dense")


def test_sbert_vectors_roundtrip(tmp_path, docs, sentence_model, fitted):
    path = fitted["sbert"].save_vectors(tmp_path / "index" / "sbert.npy")
    assert path.exists() and path.with_suffix(".json").exists()

    class NoEncode:  # fit on the same docs must reuse the loaded vectors, not re-encode them
        def encode(self, texts, **kw):
            if len(texts) > 1:
                raise AssertionError("corpus re-encoded")
            return sentence_model.encode(texts, **kw)

    loaded = SbertScorer(model=NoEncode()).load_vectors(path, docs).fit(docs)
    q = QUERIES[0][0]
    np.testing.assert_allclose(loaded.score(q), fitted["sbert"].score(q), atol=1e-5)
    with pytest.raises(ValueError, match="different corpus"):
        SbertScorer(model=sentence_model).load_vectors(path, [d + "!" for d in docs])


def test_measure_latency(fitted):
    ms = measure_latency(fitted["tfidf"], [q for q, _ in QUERIES], repeats=1)
    assert ms > 0


# ---------------------------------------------------------------------------- RAMP


@pytest.mark.parametrize("method", list(SCORERS))
def test_retriever_top1(programs, sentence_model, method):
    retriever = Retriever(programs, RetrievalConfig(method=method), sentence_model=sentence_model,
                          rewriter=OfflineRewriter(VOCAB))
    for query, expected in QUERIES:
        hits = retriever.retrieve(query)
        assert len(hits) == 2 and [h.rank for h in hits] == [1, 2]
        assert hits[0].program_id == expected
        h = hits[0]
        assert h.final == pytest.approx(0.25 * h.coarse + 0.75 * h.fine)
        assert h.tasks == retriever.program(h.program_id).tasks


def test_a_repeated_query_is_embedded_once_and_ranks_the_same(programs, sentence_model):
    """The loop retries a sub-instruction: its fine-scoring embedding is kept, and the hits do not change."""
    calls = []

    class Counting:
        def encode(self, texts, **kw):
            calls.append(list(texts))
            return sentence_model.encode(texts, **kw)

    fresh = Retriever(programs, RetrievalConfig(), sentence_model=sentence_model, rewriter=OfflineRewriter(VOCAB))
    kept = Retriever(programs, RetrievalConfig(), sentence_model=Counting(), rewriter=OfflineRewriter(VOCAB))
    for query, _ in QUERIES + QUERIES:
        assert kept.retrieve(query) == fresh.retrieve(query)
    queries = [c for c in calls if len(c) == 1]                 # the codebase's templates: one batch, once
    assert len(calls) == len(queries) + 1 and len(queries) == len({kept.rewrite(q) or q for q, _ in QUERIES})


def test_lam_one_equals_coarse_order(programs, sentence_model):
    cfg = RetrievalConfig(coarse_k=6, fine_k=6, lam=1.0)
    retriever = Retriever(programs, cfg, sentence_model=sentence_model)
    for query, _ in QUERIES:
        hits = retriever.retrieve(query)
        coarse = retriever.scorer.score(query)
        expected = sorted(range(len(programs)), key=lambda i: (-coarse[i], programs[i].id))
        assert [h.program_id for h in hits] == [programs[i].id for i in expected]
        assert all(h.final == pytest.approx(h.coarse) for h in hits)


def test_rerank_off_keeps_coarse_order(programs):
    retriever = Retriever(programs, RetrievalConfig(method="bm25", fine_k=3, use_rerank=False))
    hits = retriever.retrieve(QUERIES[1][0])
    assert all(h.fine is None for h in hits)
    assert [h.coarse for h in hits] == sorted((h.coarse for h in hits), reverse=True)


def test_use_coarse_false_considers_all_programs(programs, sentence_model):
    class Spy:
        seen: list[str] = []

        def encode(self, texts, **kw):
            self.seen.extend(texts)
            return sentence_model.encode(texts, **kw)

    cfg = RetrievalConfig(use_coarse=False, coarse_k=1, fine_k=1)
    retriever = Retriever(programs, cfg, sentence_model=Spy())
    assert retriever.scorer is None
    hits = retriever.retrieve("Rotate the green heart 120 degrees.")
    assert hits[0].program_id == "rotate_object" and hits[0].coarse is None
    assert hits[0].final == hits[0].fine
    assert len(Spy.seen) == len(programs) + 1  # every template once, then the query
    all_hits = Retriever(programs, RetrievalConfig(use_coarse=False, coarse_k=6, fine_k=6),
                         sentence_model=sentence_model).retrieve("Rotate the green heart.")
    assert {h.program_id for h in all_hits} == {p.id for p in programs}
    # With coarse on and coarse_k=1, the reranker only ever sees one candidate.
    narrow = Retriever(programs, RetrievalConfig(coarse_k=1, fine_k=1), sentence_model=sentence_model)
    query = "Restore the objects to their original positions in this scene."
    best_coarse = programs[int(np.argmax(narrow.scorer.score(query)))].id
    assert narrow.retrieve(query)[0].program_id == best_coarse


def test_explicit_rewritten_is_used(programs, sentence_model):
    retriever = Retriever(programs, RetrievalConfig(use_coarse=False, coarse_k=6, fine_k=1),
                          sentence_model=sentence_model)
    hits = retriever.retrieve("do the thing", rewritten="Rotate the {object1} {object2} degrees.")
    assert hits[0].program_id == "rotate_object"
    assert hits[0].fine == pytest.approx(1.0, abs=1e-4)  # identical to the canonical template


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("fine_k", {"coarse_k": 2, "fine_k": 3}),
        ("coarse_k", {"coarse_k": 0, "fine_k": 0}),
        ("fine_k", {"fine_k": 0}),
        ("lam", {"lam": 1.5}),
        ("lam", {"lam": -0.1}),
        ("method", {"method": "dense"}),
        ("use_rerank", {"use_coarse": False, "use_rerank": False}),
        ("doc_fields", {"doc_fields": ("instruction", "nope")}),
        ("coarse_k", {"coarse_k": 2.5}),
        ("use_coarse", {"use_coarse": "yes"}),
    ],
)
def test_config_validation_names_field(field, kwargs):
    with pytest.raises(ValueError, match=rf"RetrievalConfig\.{field}"):
        RetrievalConfig(**kwargs)


def test_order_for_prompt_reverse_puts_best_last(programs, sentence_model):
    retriever = Retriever(programs, RetrievalConfig(fine_k=3), sentence_model=sentence_model)
    hits = retriever.retrieve(QUERIES[0][0])
    assert order_for_prompt(hits)[-1].program_id == "pick_place"
    assert order_for_prompt(hits, reverse=False)[0].program_id == "pick_place"
    assert [h.rank for h in order_for_prompt(hits)] == [3, 2, 1]
    forward = Retriever(programs, RetrievalConfig(fine_k=3, reverse_order=False, use_rerank=False))
    assert forward.order_for_prompt(forward.retrieve(QUERIES[0][0]))[0].rank == 1


def test_random_baseline_deterministic(programs):
    a = random_baseline(programs, 3, seed=7)
    assert a == random_baseline(list(reversed(programs)), 3, seed=7)
    assert len({h.program_id for h in a}) == 3
    draws = {tuple(h.program_id for h in random_baseline(programs, 3, seed=s)) for s in range(10)}
    assert len(draws) > 1
    retriever = Retriever(programs, RetrievalConfig(use_rerank=False, seed=7, fine_k=3, coarse_k=3))
    assert retriever.random_baseline() == a
    assert all(isinstance(h, Hit) and h.coarse is None for h in a)


# ---------------------------------------------------------------------------- CLI


def test_cli_prints_json(capsys):
    rc = retrieve_cli.main(["Rotate the green heart 90 degrees.", "retrieval.method=bm25",
                            "retrieval.coarse_k=4", "retrieval.use_rerank=false",
                            "--codebase", str(FIXTURES)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert out["config"]["method"] == "bm25" and out["config"]["coarse_k"] == 4
    assert out["hits"][0]["program_id"] == "rotate_object"
    assert set(out["hits"][0]) >= {"program_id", "tasks", "coarse", "fine", "final"}


def test_cli_with_rerank(capsys, sentence_model):
    rc = retrieve_cli.main([f"--codebase={FIXTURES}", "Put the red swirl block into the blue bowl.",
                            "retrieval.lam=0.5", "retrieval.fine_k=1"])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    assert [h["program_id"] for h in out["hits"]] == ["pick_place"]
    assert out["rewritten"] == "Put the {object1} into the {object2}."


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["x", "retrieval.nope=1"], "retrieval.nope"),
        (["x", "method=bm25"], "'method'"),
        (["x", "retrieval.coarse_k=many"], "coarse_k"),
        (["x", "retrieval.fine_k=9"], "fine_k"),
        (["x", "retrieval.method=dense"], "method"),
    ],
)
def test_cli_errors(capsys, args, message):
    assert retrieve_cli.main([*args, "--codebase", str(FIXTURES)]) == 2
    assert message in capsys.readouterr().err


def test_cli_answers_a_file_of_queries_with_one_retriever(capsys, tmp_path, monkeypatch):
    queries = tmp_path / "queries.jsonl"
    queries.write_text('{"instruction": "Rotate the green heart 90 degrees."}\n\n'
                       '"Put the red swirl block into the blue bowl."\nRearrange to this scene.\n')
    built = []
    real = retrieve_cli.Retriever.from_codebase
    monkeypatch.setattr(retrieve_cli.Retriever, "from_codebase",
                        classmethod(lambda cls, *a, **k: built.append(1) or real(*a, **k)))
    rc = retrieve_cli.main(["--file", str(queries), "retrieval.method=bm25", "retrieval.use_rerank=false",
                            "--codebase", str(FIXTURES)])
    assert rc == 0 and len(built) == 1
    lines = [json.loads(x) for x in capsys.readouterr().out.splitlines()]
    assert [x["instruction"] for x in lines] == ["Rotate the green heart 90 degrees.",
                                                 "Put the red swirl block into the blue bowl.",
                                                 "Rearrange to this scene."]
    assert lines[0]["hits"][0]["program_id"] == "rotate_object"
    bad = tmp_path / "bad.jsonl"
    bad.write_text('"ok"\n{"instruction": 3}\n')
    assert retrieve_cli.main(["--file", str(bad), "--codebase", str(FIXTURES)]) == 2
    assert "bad.jsonl:2" in capsys.readouterr().err
    assert retrieve_cli.main(["--file", str(queries), "also a query", "--codebase", str(FIXTURES)]) == 2
