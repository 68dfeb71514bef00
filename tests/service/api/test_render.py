"""The edge page's fast writer against the contract's model: the same document."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from app.contract.common import MAX_INT64
from app.contract.models import EdgeOut, EdgePage
from app.service.api.render import edge_page, json_bytes

ids = st.integers(0, MAX_INT64)
reals = st.none() | st.floats(allow_nan=True, allow_infinity=True)
rows = st.tuples(ids, ids, ids, reals, reals | st.lists(st.floats(), max_size=8), ids)


@given(st.integers(1, 2**31 - 1), st.lists(rows, max_size=50), st.none() | st.text(max_size=30))
def test_an_edge_page_is_byte_for_byte_what_the_model_writes(model, page, cursor):
    """Floats shortest-round-trip, inf and NaN as null, ids up to 2⁶³−1, vector rewards."""
    expected = json_bytes(EdgePage(model=model, next_cursor=cursor, items=[
        EdgeOut(src=s, action=a, dst=d, q=q, reward=r, visits=v) for s, a, d, q, r, v in page]))
    assert edge_page(model, page, cursor).body == expected.body
