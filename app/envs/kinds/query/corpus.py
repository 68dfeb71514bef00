"""Review corpora in the Amazon-reviews JSON-lines format, gzip-compressed or plain.

One review a line::

    {"reviewerID": "A2SUAM1J3GNN3B", "asin": "0000013714", "reviewerName": "J. McDonald",
     "helpful": [2, 3], "reviewText": "I bought this for …", "overall": 5.0,
     "summary": "Heavenly Highway Hymns", "unixReviewTime": 1252800000,
     "reviewTime": "09 13, 2009"}

Required: ``reviewerID``, ``asin``, ``reviewText`` (strings) and ``overall`` (a number); the
others are optional and extra fields (``vote``, ``style``, ``verified``, …) are ignored. The
2014 dump's "loose" lines (Python literals with single quotes) are read too, and so are the
2023 dump's field names (``user_id``, ``rating``, ``title``, ``text``, ``timestamp`` in ms).
Compression is told by the file's first bytes (gzip's magic ``1f 8b``), not by its name.
Reading streams: :func:`iter_reviews` holds one line at a time. A malformed record raises
:class:`CorpusError` naming the file and the line.

The project ships a small corpus, ``app/envs/kinds/query/data/reviews_camera.jsonl.gz``
(package data, found through :mod:`importlib.resources`, so it resolves in an editable install and
in a wheel alike), written by ``scripts/make_review_corpus.py``.
"""

from __future__ import annotations

import ast
import gzip
import hashlib
import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import IO, Any, cast

DEFAULT_CORPUS = "reviews_camera.jsonl.gz"
"""The shipped corpus, under ``app/envs/kinds/query/data/``."""
GZIP_MAGIC = b"\x1f\x8b"

_ALIASES = {  # the 2023 dump's names -> the classic ones
    "user_id": "reviewerID",
    "rating": "overall",
    "title": "summary",
    "text": "reviewText",
}


class CorpusError(ValueError):
    """A corpus file that cannot be read, or a malformed record in it (``line`` set)."""

    def __init__(self, message: str, source: str, line: int | None = None) -> None:
        where = f"{source}:{line}" if line is not None else source
        super().__init__(f"{where}: {message}")
        self.source = source
        self.line = line


@dataclass(frozen=True)
class Review:
    """One review, with the Amazon fields under Python names."""

    reviewer_id: str
    asin: str
    text: str
    """``reviewText``."""
    overall: float
    summary: str = ""
    reviewer_name: str | None = None
    helpful: tuple[int, int] | None = None
    """``[helpful votes, total votes]``."""
    unix_time: int | None = None
    review_time: str | None = None

    @property
    def document(self) -> str:
        """What an embedding reads: the summary, then the text."""
        if not self.summary:
            return self.text
        end = "" if self.summary.endswith((".", "!", "?")) else "."
        return f"{self.summary}{end} {self.text}"

    def to_json(self) -> dict[str, Any]:
        """The record in the Amazon field names (optional fields only when set)."""
        out: dict[str, Any] = {"reviewerID": self.reviewer_id, "asin": self.asin}
        if self.reviewer_name is not None:
            out["reviewerName"] = self.reviewer_name
        if self.helpful is not None:
            out["helpful"] = list(self.helpful)
        out["reviewText"] = self.text
        out["overall"] = self.overall
        out["summary"] = self.summary
        if self.unix_time is not None:
            out["unixReviewTime"] = self.unix_time
        if self.review_time is not None:
            out["reviewTime"] = self.review_time
        return out


@dataclass(frozen=True)
class Corpus:
    """Reviews in file order, where they came from, and a digest of their content."""

    reviews: tuple[Review, ...]
    source: str
    """The path read, or ``package:<name>`` for the shipped corpus."""
    digest: str
    """sha256 of the reviews' canonical JSON (independent of compression and whitespace): what
    an embedding cache and an env name are keyed by."""

    def __len__(self) -> int:
        return len(self.reviews)

    @property
    def documents(self) -> list[str]:
        return [r.document for r in self.reviews]

    @classmethod
    def from_reviews(cls, reviews: Iterable[Review], source: str = "memory") -> Corpus:
        items = tuple(reviews)
        return cls(items, source, corpus_digest(items))


def corpus_digest(reviews: Iterable[Review]) -> str:
    h = hashlib.sha256()
    for r in reviews:
        h.update(json.dumps(r.to_json(), sort_keys=True, ensure_ascii=False).encode())
        h.update(b"\n")
    return h.hexdigest()


def _text_field(record: dict[str, Any], key: str, required: bool) -> str | None:
    value = record.get(key)
    if value is None:
        if required:
            raise ValueError(f"missing field {key!r}")
        return None
    if not isinstance(value, str):
        raise ValueError(f"field {key!r} must be a string, got {type(value).__name__}")
    return value


def _int_field(record: dict[str, Any], key: str) -> int | None:
    value = record.get(key)
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float) or value != int(value):
        raise ValueError(f"field {key!r} must be an integer, got {value!r}")
    return int(value)


def parse_record(record: Any) -> Review:
    """A :class:`Review` from one decoded line; ``ValueError`` says what is wrong."""
    if not isinstance(record, dict):
        raise ValueError(f"a record must be a JSON object, got {type(record).__name__}")
    if "reviewText" not in record and "text" in record:  # the 2023 names
        record = {_ALIASES.get(k, k): v for k, v in record.items()}
        if isinstance(record.get("timestamp"), int | float):
            record.setdefault("unixReviewTime", int(record["timestamp"]) // 1000)
    overall = record.get("overall")
    if overall is None:
        raise ValueError("missing field 'overall'")
    if isinstance(overall, bool) or not isinstance(overall, int | float):
        raise ValueError(f"field 'overall' must be a number, got {overall!r}")
    helpful = record.get("helpful")
    if helpful is not None:
        if (
            not isinstance(helpful, list | tuple)
            or len(helpful) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in helpful)
        ):
            raise ValueError(f"field 'helpful' must be two integers, got {helpful!r}")
        helpful = (int(helpful[0]), int(helpful[1]))
    return Review(
        reviewer_id=str(_text_field(record, "reviewerID", True)),
        asin=str(_text_field(record, "asin", True)),
        text=str(_text_field(record, "reviewText", True)),
        overall=float(overall),
        summary=_text_field(record, "summary", False) or "",
        reviewer_name=_text_field(record, "reviewerName", False),
        helpful=helpful,
        unix_time=_int_field(record, "unixReviewTime"),
        review_time=_text_field(record, "reviewTime", False),
    )


def _decode(line: str) -> Any:
    try:
        return json.loads(line)
    except json.JSONDecodeError as exc:
        if line.lstrip().startswith("{"):
            try:  # the 2014 dump's loose format: a Python dict literal
                return ast.literal_eval(line)
            except (ValueError, SyntaxError, MemoryError, RecursionError):
                pass
        raise ValueError(f"not JSON: {exc.msg} at column {exc.colno}") from None


def _open(path: Path) -> IO[bytes]:
    with path.open("rb") as probe:
        magic = probe.read(2)
    if magic == GZIP_MAGIC:
        return cast(IO[bytes], gzip.open(path, "rb"))
    return path.open("rb")


def iter_reviews(path: str | Path) -> Iterator[Review]:
    """Stream the reviews of a file, gzip or plain; blank lines are skipped."""
    p = Path(path)
    source = str(p)
    try:
        stream = _open(p)
    except OSError as exc:
        raise CorpusError(f"cannot open: {exc.strerror or exc}", source) from exc
    with stream:
        lineno = 0
        try:
            for lineno, raw in enumerate(stream, start=1):
                if not raw.strip():
                    continue
                try:
                    line = raw.decode("utf-8")
                    review = parse_record(_decode(line))
                except UnicodeDecodeError:
                    raise CorpusError("not UTF-8 text", source, lineno) from None
                except ValueError as exc:
                    raise CorpusError(str(exc), source, lineno) from None
                yield review
        except (OSError, EOFError, gzip.BadGzipFile) as exc:
            raise CorpusError(f"corrupt file after line {lineno}: {exc}", source) from exc


def default_corpus_path() -> Path:
    """The shipped corpus's file (package data; a regular file in any non-zip install)."""
    return Path(str(resources.files("app.envs.kinds.query").joinpath("data", DEFAULT_CORPUS)))


def load_corpus(path: str | Path | None = None, limit: int | None = None) -> Corpus:
    """Read a whole corpus (the shipped one by default); at most ``limit`` reviews."""
    if path is None:
        p, source = default_corpus_path(), f"package:{DEFAULT_CORPUS}"
    else:
        p = Path(path)
        source = str(p)
    reviews: list[Review] = []
    for review in iter_reviews(p):
        if limit is not None and len(reviews) >= limit:
            break
        reviews.append(review)
    if not reviews:
        raise CorpusError("no reviews in the file", source)
    return Corpus(tuple(reviews), source, corpus_digest(reviews))


def write_reviews(reviews: Iterable[Review], path: str | Path) -> Path:
    """Write JSON lines, gzip-compressed when the name ends in ``.gz``."""
    p = Path(path)
    body = "".join(json.dumps(r.to_json(), ensure_ascii=False) + "\n" for r in reviews).encode()
    if p.name.endswith(".gz"):
        with p.open("wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw,
                                                mtime=0) as gz:
            gz.write(body)
    else:
        p.write_bytes(body)
    return p
