#!/usr/bin/env python3
"""Write qstore's small review corpus: camera and electronics reviews in the Amazon format.

The Query Refinement env (``app/envs/kinds/query/model.py``) needs reviews in the Amazon-reviews
JSON-lines format (``reviewerID``, ``asin``, ``reviewerName``, ``helpful``, ``reviewText``,
``overall``, ``summary``, ``unixReviewTime``, ``reviewTime``). This script writes one offline:
no network, no language model, only templated sentences that mention the paper's features
(Camera, Wide Lens, Shutter, Digital, ISO, Lightweight, Affordable) and four more
(Battery, Zoom, Autofocus, Video) in varied wording, for eight fictional cameras
and eight other electronics.

Deterministic: the same ``--seed`` writes the same bytes (the gzip header carries no time), so
the shipped file can be checked against a fresh run::

    # writes app/envs/kinds/query/data/reviews_camera.jsonl.gz
    python scripts/make_review_corpus.py
    python scripts/make_review_corpus.py --out reviews.jsonl   # plain JSON lines

Each product has a profile: the features its reviews praise (each review mentions a random
part of it, in one of several phrasings) and, sometimes, one it is criticised for. The target
camera (``Falcon Pro 24``, asin ``B00FALC024``) has the most reviews, so it is what the env's
default target rule (the most-reviewed product's representative review) picks.
"""

from __future__ import annotations

import argparse
import gzip
import json
import random
import string
import sys
from datetime import UTC, datetime
from pathlib import Path

DEFAULT_OUT = (Path(__file__).resolve().parent.parent / "app" / "envs" / "kinds" / "query" / "data"
               / "reviews_camera.jsonl.gz")
DEFAULT_SEED = 2024

# --- what each feature sounds like ----------------------------------------------------------
# Several phrasings per feature; most repeat the feature's own word(s), some only paraphrase it
# (which a bag-of-words embedding misses and a sentence embedding may not).

PRAISE: dict[str, list[str]] = {
    "Camera": [
        "This camera does everything I asked of it.",
        "As a camera for travel it is hard to beat.",
        "The camera feels solid and well built.",
        "Best camera I have owned so far.",
        "I upgraded from an older camera and the difference is clear.",
    ],
    "Wide Lens": [
        "The wide lens fits a whole room into one frame.",
        "With the wide-angle lens landscapes look huge.",
        "The lens is wide enough for group shots in small spaces.",
        "A wide lens like this is perfect for architecture.",
        "The field of view is very wide, great for interiors.",
    ],
    "Shutter": [
        "The shutter is fast and quiet.",
        "Shutter speed goes up to 1/8000, which freezes any motion.",
        "There is almost no shutter lag.",
        "The shutter button has a nice half-press feel.",
        "Burst mode with the electronic shutter is impressive.",
    ],
    "Digital": [
        "The digital viewfinder is bright and sharp.",
        "Digital stabilization keeps handheld clips steady.",
        "Crisp digital images straight out of the box.",
        "The digital menus are easy to navigate.",
        "It has a clean digital display.",
    ],
    "ISO": [
        "ISO performance is clean up to 6400.",
        "High ISO noise is very low, so night shots work.",
        "Even at ISO 3200 the pictures stay usable.",
        "Low light is handled well thanks to the high sensitivity.",
        "Auto ISO picks sensible values indoors.",
    ],
    "Lightweight": [
        "It is lightweight, I carry it all day without noticing.",
        "Very lightweight body, great for hiking.",
        "So light it fits in a jacket pocket.",
        "The lightweight design makes it easy to hold with one hand.",
        "It weighs almost nothing.",
    ],
    "Affordable": [
        "It is affordable for what you get.",
        "Very affordable compared to the big brands.",
        "Great value at this price.",
        "An affordable option that does not feel cheap.",
        "Budget friendly and still good quality.",
    ],
    "Battery": [
        "The battery lasts a full day of shooting.",
        "Battery life is excellent.",
        "It charges quickly over USB and the battery holds up.",
    ],
    "Zoom": [
        "The optical zoom reaches far without losing detail.",
        "Zoom is smooth and quiet.",
        "I use the 10x zoom all the time.",
    ],
    "Autofocus": [
        "Autofocus locks on instantly.",
        "The autofocus tracks moving kids well.",
        "Eye autofocus is reliable.",
    ],
    "Video": [
        "4K video looks fantastic.",
        "Video quality is smooth at 60 frames per second.",
        "I mostly shoot video and it is great for that.",
    ],
}

CRITICISM: dict[str, list[str]] = {
    "Wide Lens": ["The lens is not wide enough for landscapes.",
                  "I wish the lens were wider."],
    "Shutter": ["The shutter is loud and slow.", "Shutter lag made me miss shots."],
    "Digital": ["The digital zoom is useless.", "The digital screen washes out in sun."],
    "ISO": ["Above ISO 800 the noise is terrible.", "Low light photos are grainy."],
    "Lightweight": ["It is heavy, not lightweight at all.", "Too bulky to carry around."],
    "Affordable": ["Not affordable, the price is too high.", "Overpriced for what it does."],
    "Battery": ["The battery dies after an hour.", "Battery life is poor."],
    "Zoom": ["The zoom is slow and noisy."],
    "Autofocus": ["Autofocus hunts in dim rooms."],
    "Video": ["Video overheats after ten minutes."],
    "Camera": ["As a camera it is disappointing."],
}

FILLER = [
    "Shipping was fast and the box was well packed.",
    "I bought it for a trip to {place} and it did not let me down.",
    "Setup took a few minutes.",
    "My {person} uses it every weekend.",
    "The manual could be clearer.",
    "Customer service answered within a day.",
    "I have had it for {months} months now.",
    "Would recommend it to a friend.",
    "It came with a strap and a small case.",
    "The buttons are placed sensibly.",
]
PLACES = ["Iceland", "Japan", "the coast", "Yosemite", "Rome", "a wedding", "the mountains"]
PEOPLE = ["wife", "husband", "son", "daughter", "brother", "friend", "dad"]

SUMMARY_GOOD = ["Great {kind}", "Love the {feature}", "Excellent {kind} for the money",
                "{feature} is the highlight", "Five stars", "Does the job well",
                "Very happy with the {name}", "Solid {kind}"]
SUMMARY_MIXED = ["Good but {feature} disappoints", "Mixed feelings", "Okay {kind}",
                 "Almost great", "{name}: decent, not perfect"]
SUMMARY_BAD = ["Returned it", "Not worth it", "Disappointed by the {feature}", "Avoid"]

# --- the products ---------------------------------------------------------------------------
# (asin, name, kind, praised features, criticised features, number of reviews)

PRODUCTS: list[tuple[str, str, str, list[str], list[str], int]] = [
    ("B00FALC024", "Falcon Pro 24", "camera",
     ["Camera", "Wide Lens", "ISO", "Lightweight", "Digital", "Autofocus"], ["Affordable"], 44),
    ("B00KEST700", "Kestrel Z7", "camera",
     ["Camera", "Shutter", "ISO", "Autofocus", "Video"], ["Lightweight", "Affordable"], 30),
    ("B00WREN110", "Wren Compact 110", "camera",
     ["Camera", "Lightweight", "Affordable", "Zoom", "Digital"], ["ISO", "Shutter"], 28),
    ("B00HERON3X", "Heron 3X", "camera",
     ["Camera", "Wide Lens", "Shutter", "Video"], ["Battery"], 26),
    ("B00OSPREY9", "Osprey 9", "camera",
     ["Camera", "Zoom", "Battery", "Affordable"], ["Wide Lens"], 24),
    ("B00LARK050", "Lark 50 Action", "camera",
     ["Camera", "Wide Lens", "Lightweight", "Video", "Affordable"], ["ISO"], 24),
    ("B00PETREL6", "Petrel 6 Mirrorless", "camera",
     ["Camera", "Digital", "Shutter", "ISO", "Lightweight"], ["Battery", "Affordable"], 22),
    ("B00SWIFT88", "Swift 88 Instant", "camera",
     ["Camera", "Affordable", "Lightweight"], ["Digital", "ISO"], 20),
    ("B01AUDIO45", "Sonara 45 Headphones", "headphones",
     ["Lightweight", "Battery", "Affordable"], ["Digital"], 16),
    ("B01TABLET8", "Pagelight 8 Tablet", "tablet",
     ["Digital", "Lightweight", "Battery", "Camera"], ["Affordable"], 16),
    ("B01PHONE12", "Orbit 12 Phone", "phone",
     ["Camera", "Wide Lens", "Video", "Battery"], ["Affordable"], 18),
    ("B01SPEAK20", "Boomlet 20 Speaker", "speaker",
     ["Affordable", "Battery", "Lightweight"], [], 12),
    ("B01WATCH03", "Pulse 3 Watch", "smartwatch",
     ["Digital", "Lightweight", "Battery"], ["Affordable"], 12),
    ("B01LAPTOP5", "Featherbook 5 Laptop", "laptop",
     ["Lightweight", "Digital", "Battery", "Camera"], ["Affordable"], 14),
    ("B01DASHC4M", "RoadEye Dash Cam", "dash cam",
     ["Camera", "Wide Lens", "Video", "Affordable"], ["ISO"], 14),
    ("B01TRIPOD7", "Steady 7 Tripod", "tripod",
     ["Lightweight", "Affordable"], ["Camera"], 10),
]

FIRST = ["Alex", "Sam", "Jordan", "Taylor", "Chris", "Pat", "Robin", "Casey", "Jamie", "Morgan",
         "Lee", "Dana", "Kim", "Avery", "Riley", "Quinn"]
LAST = ["Smith", "Garcia", "Chen", "Okafor", "Müller", "Rossi", "Nakamura", "Silva", "Novak",
        "Dubois", "Khan", "Larsen"]

T0 = int(datetime(2012, 1, 1, tzinfo=UTC).timestamp())
T1 = int(datetime(2014, 7, 1, tzinfo=UTC).timestamp())


def _fill(rng: random.Random, sentence: str) -> str:
    return sentence.format(place=rng.choice(PLACES), person=rng.choice(PEOPLE),
                           months=rng.randint(2, 18))


def _review(rng: random.Random, product: tuple[str, str, str, list[str], list[str], int],
            used_ids: set[str]) -> dict[str, object]:
    asin, name, kind, good, bad, _ = product
    k = rng.randint(min(2, len(good)), min(4, len(good)))
    praised = rng.sample(good, k)
    criticised = rng.sample(bad, 1) if bad and rng.random() < 0.3 else []
    # reviews of one product tend to say a thing in the same words: its signature phrasing of
    # each feature comes first, other phrasings now and then
    signature = random.Random(asin)
    sentences = [PRAISE[f][signature.randrange(len(PRAISE[f]))] if rng.random() < 0.6
                 else rng.choice(PRAISE[f]) for f in praised]
    sentences += [rng.choice(CRITICISM[f]) for f in criticised]
    sentences += [_fill(rng, s) for s in rng.sample(FILLER, rng.randint(0, 2))]
    rng.shuffle(sentences)
    if rng.random() < 0.8:
        when_bought = rng.choice(["last month", "as a gift", "on sale", "after much research"])
        sentences.insert(0, f"I bought the {name} {when_bought}.")
    overall = float(rng.choice([2, 3, 3, 4] if criticised else [4, 4, 5, 5, 5]))
    if overall >= 4:
        template = rng.choice(SUMMARY_GOOD)
        feature = rng.choice(praised)
    elif overall == 3:
        template = rng.choice(SUMMARY_MIXED)
        feature = criticised[0] if criticised else rng.choice(praised)
    else:
        template = rng.choice(SUMMARY_BAD)
        feature = criticised[0] if criticised else rng.choice(praised)
    summary = template.format(kind=kind, feature=feature.lower(), name=name)
    while True:
        reviewer = "A" + "".join(rng.choices(string.ascii_uppercase + string.digits, k=13))
        if reviewer not in used_ids:
            used_ids.add(reviewer)
            break
    votes = rng.randint(0, 12)
    when = rng.randint(T0, T1)
    date = datetime.fromtimestamp(when, tz=UTC)
    return {
        "reviewerID": reviewer,
        "asin": asin,
        "reviewerName": f"{rng.choice(FIRST)} {rng.choice(LAST)}",
        "helpful": [rng.randint(0, votes), votes],
        "reviewText": " ".join(sentences),
        "overall": overall,
        "summary": summary,
        "unixReviewTime": when,
        "reviewTime": f"{date.month:02d} {date.day}, {date.year}",
    }


def make_reviews(seed: int = DEFAULT_SEED) -> list[dict[str, object]]:
    """Every review, in a seeded shuffled order."""
    rng = random.Random(seed)
    used: set[str] = set()
    reviews = [_review(rng, p, used) for p in PRODUCTS for _ in range(p[5])]
    rng.shuffle(reviews)
    return reviews


def write(reviews: list[dict[str, object]], out: Path) -> None:
    """JSON lines, gzip-compressed when the name ends in ``.gz`` (with no time in the header)."""
    body = "".join(json.dumps(r, ensure_ascii=False) + "\n" for r in reviews).encode()
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.name.endswith(".gz"):
        with out.open("wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw,
                                                  mtime=0, compresslevel=9) as gz:
            gz.write(body)
    else:
        out.write_bytes(body)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT)
    parser.add_argument("--seed", type=int, default=DEFAULT_SEED)
    args = parser.parse_args(argv)
    reviews = make_reviews(args.seed)
    write(reviews, args.out)
    print(f"wrote {len(reviews)} reviews of {len(PRODUCTS)} products to {args.out}",
          file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
