"""The review corpus loader (app/envs/kinds/query/corpus.py) and the shipped corpus's generator
script."""

from __future__ import annotations

import gzip
import importlib.util
import json
from collections import Counter
from pathlib import Path

import pytest

from app.envs.kinds.query.corpus import (
    Corpus,
    CorpusError,
    Review,
    default_corpus_path,
    iter_reviews,
    load_corpus,
    write_reviews,
)

ROOT = Path(__file__).resolve().parents[3]
SCRIPT = ROOT / "scripts" / "make_review_corpus.py"

GOOD = {
    "reviewerID": "A2SUAM1J3GNN3B", "asin": "0000013714", "reviewerName": "J. McDonald",
    "helpful": [2, 3], "reviewText": "I bought this for my husband.", "overall": 5.0,
    "summary": "Heavenly Highway Hymns", "unixReviewTime": 1252800000,
    "reviewTime": "09 13, 2009",
}


def lines(*records: object) -> str:
    return "".join((r if isinstance(r, str) else json.dumps(r)) + "\n" for r in records)


def other(**changes: object) -> dict[str, object]:
    return {**GOOD, "reviewerID": "A1", "asin": "B1", **changes}


# --- reading -------------------------------------------------------------------------------


@pytest.fixture
def write(tmp_path):
    """``write(text_or_bytes, name="reviews.jsonl", gz=False)`` -> the file's path."""
    count = 0

    def _write(data: str | bytes, name: str = "reviews.jsonl", gz: bool = False) -> Path:
        nonlocal count
        count += 1
        raw = data.encode() if isinstance(data, str) else data
        path = tmp_path / str(count) / name
        path.parent.mkdir()
        path.write_bytes(gzip.compress(raw, mtime=0) if gz else raw)
        return path

    return _write


def test_a_record_becomes_a_review(write):
    [r] = list(iter_reviews(write(lines(GOOD))))
    assert r == Review(
        reviewer_id="A2SUAM1J3GNN3B", asin="0000013714", text="I bought this for my husband.",
        overall=5.0, summary="Heavenly Highway Hymns", reviewer_name="J. McDonald",
        helpful=(2, 3), unix_time=1252800000, review_time="09 13, 2009",
    )
    assert r.document == "Heavenly Highway Hymns. I bought this for my husband."
    assert r.to_json() == GOOD


@pytest.mark.parametrize(("name", "gz"), [
    ("r.jsonl", False), ("r.jsonl.gz", True),
    ("r.jsonl", True),       # gzip told by its magic bytes, whatever the name
    ("r.jsonl.gz", False),   # and a plain file read as plain despite its name
])
def test_gzip_and_plain_read_the_same(write, name, gz):
    text = lines(GOOD, other(), "", other(reviewerID="A2", summary=""))  # a blank line
    corpus = load_corpus(write(text, name, gz))
    assert [r.reviewer_id for r in corpus.reviews] == ["A2SUAM1J3GNN3B", "A1", "A2"]
    assert corpus.reviews[2].document == GOOD["reviewText"]  # no summary: just the text
    assert corpus.digest == load_corpus(write(text)).digest


def test_write_then_read_round_trips(tmp_path):
    reviews = load_corpus().reviews[:20]
    for name in ("out.jsonl", "out.jsonl.gz"):
        path = write_reviews(reviews, tmp_path / name)
        again = load_corpus(path)
        assert again.reviews == reviews
        assert again.digest == Corpus.from_reviews(reviews).digest
    assert (tmp_path / "out.jsonl.gz").read_bytes()[:2] == b"\x1f\x8b"


def test_the_2014_loose_format_and_the_2023_field_names(write):
    loose = str({**GOOD, "reviewText": "it's fine"})  # a Python literal with quotes inside
    modern = {"user_id": "U9", "asin": "B9", "rating": 4, "title": "ok", "text": "nice",
              "timestamp": 1588687728923, "verified_purchase": True}
    a, b = iter_reviews(write(lines(loose, modern)))
    assert a.text == "it's fine" and a.reviewer_id == GOOD["reviewerID"]
    assert (b.reviewer_id, b.asin, b.overall, b.summary, b.text, b.unix_time) == (
        "U9", "B9", 4.0, "ok", "nice", 1588687728)


@pytest.mark.parametrize(("bad", "message"), [
    ('{"reviewerID": "A", "asin": ', "not JSON"),
    ("[1, 2]", "must be a JSON object"),
    (json.dumps({k: v for k, v in GOOD.items() if k != "asin"}), "missing field 'asin'"),
    (json.dumps({k: v for k, v in GOOD.items() if k != "overall"}), "missing field 'overall'"),
    (json.dumps({**GOOD, "overall": "five"}), "'overall' must be a number"),
    (json.dumps({**GOOD, "reviewText": 7}), "'reviewText' must be a string"),
    (json.dumps({**GOOD, "helpful": [1]}), "'helpful' must be two integers"),
    (json.dumps({**GOOD, "unixReviewTime": 1.5}), "'unixReviewTime' must be an integer"),
])
@pytest.mark.parametrize("gz", [False, True])
def test_a_malformed_line_is_named_by_its_number(write, bad, message, gz):
    path = write(lines(GOOD, "", other(), bad, other()), gz=gz)
    with pytest.raises(CorpusError, match=message) as info:
        load_corpus(path)
    assert info.value.line == 4
    assert str(info.value).startswith(f"{path}:4: ")


def test_reading_streams(write):
    """Records before a bad line come out before the error: nothing reads ahead."""
    reviews = iter_reviews(write(lines(GOOD, other(), "{oops")))
    assert next(reviews).asin == GOOD["asin"]
    assert next(reviews).asin == "B1"
    with pytest.raises(CorpusError) as info:
        next(reviews)
    assert info.value.line == 3


def test_unreadable_files(write, tmp_path):
    with pytest.raises(CorpusError, match="cannot open"):
        load_corpus(tmp_path / "missing.jsonl")
    with pytest.raises(CorpusError, match="no reviews"):
        load_corpus(write("\n\n"))
    with pytest.raises(CorpusError, match="not UTF-8") as info:
        load_corpus(write(b"\xff\xfe\n"))
    assert info.value.line == 1
    truncated = gzip.compress(lines(GOOD, other()).encode(), mtime=0)[:-12]
    with pytest.raises(CorpusError, match="corrupt"):
        load_corpus(write(truncated, "cut.jsonl.gz"))
    assert load_corpus(write(lines(GOOD, other(), other())), limit=2).reviews[-1].asin == "B1"


# --- the shipped corpus ----------------------------------------------------------------------


def test_the_shipped_corpus_resolves_from_the_package():
    path = default_corpus_path()
    assert path.is_file() and path.parts[-3:] == ("query", "data", "reviews_camera.jsonl.gz")
    corpus = load_corpus()
    assert corpus.source == "package:reviews_camera.jsonl.gz"
    assert 200 <= len(corpus) <= 500
    assert corpus.digest == load_corpus(path).digest
    products = Counter(r.asin for r in corpus.reviews)
    assert products.most_common(1)[0][0] == "B00FALC024"  # the target camera
    assert len(products) >= 10
    text = " ".join(r.document.lower() for r in corpus.reviews)
    for word in ("camera", "wide", "lens", "shutter", "digital", "iso", "lightweight",
                 "affordable"):
        assert word in text
    assert len({r.reviewer_id for r in corpus.reviews}) == len(corpus)


def _script():  # scripts/ is not a package
    spec = importlib.util.spec_from_file_location("make_review_corpus", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_generator_is_deterministic_and_wrote_the_shipped_file(tmp_path, write):
    script = _script()
    assert script.make_reviews(5) == script.make_reviews(5) != script.make_reviews(6)
    out = tmp_path / "again.jsonl.gz"
    assert script.main(["--out", str(out)]) == 0
    assert out.read_bytes() == default_corpus_path().read_bytes()
    plain = tmp_path / "plain.jsonl"
    script.main(["--out", str(plain), "--seed", "3"])
    assert load_corpus(plain).reviews == load_corpus(write(plain.read_bytes(), gz=True)).reviews
