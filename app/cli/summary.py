"""What the command line prints for a person: tables, and a compose response as a summary."""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any


def table(headers: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """Rows under their headers, each column as wide as its widest cell, numbers right-aligned."""
    cells = [[str(h) for h in headers]] + [["" if v is None else str(v) for v in r] for r in rows]
    widths = [max(len(row[i]) for row in cells) for i in range(len(headers))]
    lines = []
    for n, row in enumerate(cells):
        lines.append("  ".join(c.rjust(w) if n and _numeric(c) else c.ljust(w)
                               for c, w in zip(row, widths, strict=True)).rstrip())
        if n == 0:
            lines.append("  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def number(x: float) -> str:
    """A return or weight as a person writes it: ``219``, ``-0.5``, ``1.2346e+07``."""
    return f"{x:.6g}"


def _term_label(term: Mapping[str, Any]) -> str:
    name = term.get("ref") or term["task"]
    if term.get("component"):
        name = f"{name}/{term['component']}"
    return f"{name} (model {term['model']})"


def _observation(step: Mapping[str, Any]) -> str:
    return json.dumps(step["observation"], separators=(",", ":"))


def path_rows(path: Sequence[Mapping[str, Any]], max_steps: int
              ) -> tuple[list[str], list[list[object]]]:
    """The path as a table: one row a step, its action by name, its observation when the env
    has them; past ``max_steps`` (0: no limit) the first and last steps only."""
    # a column only where observations say more than the ids (a grid's are its state ids)
    observed = any(s.get("observation") not in (None, s["state"]) for s in path)
    headers = ["t", "state", "action", "next", "reward", *(["observation"] if observed else [])]
    shown = list(enumerate(path))
    if 0 < max_steps < len(path):
        head = max_steps - max_steps // 4
        shown = [*shown[:head], (-1, {}), *shown[len(path) - (max_steps - head):]]
    rows: list[list[object]] = []
    for t, step in shown:
        if t < 0:
            gap: list[object] = ["…", "", f"{len(path) - max_steps} more steps", "", ""]
            rows.append(gap + [""] * observed)
            continue
        action = step.get("action_name") or str(step["action"])
        row: list[object] = [t, step["state"], action, step["next_state"], number(step["reward"])]
        if observed:
            row.append("" if step.get("observation") is None else _observation(step))
        rows.append(row)
    return headers, rows


def policy_rows(policy: Sequence[Mapping[str, Any]], max_rows: int
                ) -> tuple[list[str], list[list[object]]]:
    """A stochastic answer's policy as a table, its first ``max_rows`` rows (0: all)."""
    observed = any(r.get("observation") not in (None, r["state"]) for r in policy)
    headers = ["state", "steps left", "action", *(["observation"] if observed else [])]
    shown = policy if max_rows <= 0 else policy[:max_rows]
    rows: list[list[object]] = []
    for r in shown:
        row: list[object] = [r["state"], "-" if r["steps_left"] is None else r["steps_left"],
                             r.get("action_name") or str(r["action"])]
        if observed:
            row.append("" if r.get("observation") is None else _observation(r))
        rows.append(row)
    if len(shown) < len(policy):
        rows.append(["…", "", f"{len(policy) - len(shown)} more rows",
                     *([""] if observed else [])])
    return headers, rows


def grid_picture(env: Mapping[str, Any] | None, path: Sequence[Mapping[str, Any]]) -> str | None:
    """The grid with the path drawn, for a Grid World env; ``None`` for any other env."""
    if not env or env.get("kind") != "grid" or not path:
        return None
    size = (env.get("params") or {}).get("size")
    if not isinstance(size, int):
        return None
    from app.plots.render import grid_text

    return grid_text(size, [path[0]["state"], *(s["next_state"] for s in path)])


def compose_summary(result: Mapping[str, Any], env: Mapping[str, Any] | None = None,
                    max_steps: int = 50) -> str:
    """A ``POST /compose`` response as a person reads it: the return and each term's, the
    guarantee, the path by action names (and observations), the grid for a grid env, and
    what the solver ran on. ``env`` is ``GET /envs/{name}``'s answer."""
    path = result["path"]
    policy = result.get("policy")
    head = f"{result['env']}: {result['solver']} from state {result['start']}, " \
        f"γ = {number(result['gamma'])}, horizon {result['horizon']}"
    if policy is None:
        lines = [
            head,
            f"return {number(result['return'])}   reached goal: "
            f"{'yes' if result['reached_goal'] else 'no'}   ({len(path)} steps)",
            f"guarantee: {result['guarantee']}",
            "",
            table(["term", "weight", "return"],
                  [[_term_label(t), number(t["weight"]), number(t["return"])]
                   for t in result["term_returns"]]),
        ]
    else:
        lines = [
            head,
            f"expected return {number(result['expected_return'])}   goal within the horizon: "
            f"{100 * result['goal_probability']:.3g} %   least-visited (s, a) used: "
            f"{result['min_visits']} visits",
            f"guarantee: {result['guarantee']}",
            "",
            table(["term", "weight", "expected", "rollout"],
                  [[_term_label(t), number(t["weight"]), number(e), number(t["return"])]
                   for t, e in zip(result["term_returns"], result["expected_returns"],
                                   strict=True)]),
        ]
    source = result.get("source")
    if source:
        lines.append(f"policy followed: model {source['model']} ({source['task']}), "
                     f"term {source['term'] + 1}")
    if policy is not None:
        lines += ["", f"policy: {len(policy)} rows (steps left '-': any not listed)",
                  table(*policy_rows(policy, max_steps)),
                  "", f"one rollout of it: return {number(result['return'])}, reached goal: "
                      f"{'yes' if result['reached_goal'] else 'no'} ({len(path)} steps)"]
    if path:
        lines += ["", table(*path_rows(path, max_steps))]
    picture = grid_picture(env, path)
    if picture is not None:
        lines += ["", picture]
    stats = result["stats"]
    lines += ["", f"graph: {stats['states']} states, {stats['edges']} edges every term "
                  f"recorded, {stats['left_out']} left out, {stats['conflicts']} conflicts; "
                  f"{stats['total_ms']:.3g} ms "
                  f"({'cached graph' if stats['cache_hit'] else 'graph loaded'})"]
    return "\n".join(lines)
