"""What the command line prints for a person: tables, an env and a compose response as
summaries, a refusal as a paragraph."""

from __future__ import annotations

import json
import textwrap
from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.envs.registry import EnvKind

SHOWN = 6
"""Goals, action names and the like listed before the rest is counted."""
PROBLEM_BODY = frozenset({"type", "title", "status", "detail", "instance", "errors"})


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


def number(x: float | None) -> str:
    """A return or weight as a person writes it: ``219``, ``-0.5``, ``1.2346e+07``; ``-`` for
    none (a term's weight, a step's reward, under a non-linear objective)."""
    return "-" if x is None else f"{x:.6g}"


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
    """A stochastic answer's policy as a table, its first ``max_rows`` rows (0: all); a
    column of steps left only where a row has them."""
    observed = any(r.get("observation") not in (None, r["state"]) for r in policy)
    timed = any(r["steps_left"] is not None for r in policy)
    headers = ["state", *(["steps left"] if timed else []), "action",
               *(["observation"] if observed else [])]
    shown = policy if max_rows <= 0 else policy[:max_rows]
    rows: list[list[object]] = []
    for r in shown:
        row: list[object] = [r["state"]]
        if timed:
            row.append("-" if r["steps_left"] is None else r["steps_left"])
        row.append(r.get("action_name") or str(r["action"]))
        if observed:
            row.append("" if r.get("observation") is None else _observation(r))
        rows.append(row)
    if len(shown) < len(policy):
        rows.append(["…", *([""] if timed else []), f"{len(policy) - len(shown)} more rows",
                     *([""] if observed else [])])
    return headers, rows


def _kind(env: Mapping[str, Any] | None) -> EnvKind[Any] | None:
    """The env's kind where this side knows it (a kind only the server has: ``None``)."""
    from app.envs.registry import get_kind, is_known

    kind = None if env is None else env.get("kind")
    return get_kind(kind) if kind is not None and is_known(kind) else None


def path_picture(env: Mapping[str, Any] | None, path: Sequence[Mapping[str, Any]]
                 ) -> str | None:
    """The path drawn as its env's kind draws one (a Grid World: the grid), or ``None``."""
    kind = _kind(env)
    if env is None or kind is None or not path:
        return None
    return kind.text_picture(env.get("params") or {},
                             [path[0]["state"], *(s["next_state"] for s in path)])


def _objective(result: Mapping[str, Any]) -> str:
    """A non-linear objective as the summary's head names it (``return`` is its value)."""
    utility = result.get("utility")
    if utility is not None:
        what = utility["expression"] if utility["kind"] == "expression" else (
            f"chebyshev w = {' '.join(map(number, utility['weights']))}, "
            f"ref = {' '.join(map(number, utility['ref']))}")
        return f"\nutility {what} (over {utility['front_points']} Pareto points)"
    reward = result.get("reward")
    return "" if reward is None else f"\nreward per step: {reward}"


def ranges(ids: Iterable[int]) -> str:
    """Sorted ids as a person writes them: ``0–5, 8, 10–12``."""
    runs: list[list[int]] = []
    for i in sorted(set(ids)):
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(str(a) if a == b else f"{a}–{b}" for a, b in runs)


def abbreviated(items: Sequence[object], shown: int = SHOWN) -> str:
    """The first ``shown`` items, and how many more: ``11, 22, 33, … (10 in all)``."""
    head = ", ".join(map(str, items[:shown]))
    return head if len(items) <= shown else f"{head}, … ({len(items)} in all)"


def _stochastic_lines(result: Mapping[str, Any], path: Sequence[Mapping[str, Any]],
                      max_steps: int, steps_left: bool, true_model: bool) -> list[str]:
    """A stochastic answer: its expectations, the policy (stationary first), one rollout."""
    policy = result["policy"]
    visits = "" if true_model else \
        f"   least-visited (s, a) used: {result['min_visits']} visits"
    lines = [
        f"expected return {number(result['expected_return'])}   goal within the horizon: "
        f"{100 * result['goal_probability']:.3g} %{visits}",
        f"guarantee: {result['guarantee']}",
        "",
        table(["term", "weight", "expected", "rollout"],
              [[_term_label(t), number(t["weight"]), number(e), number(t["return"])]
               for t, e in zip(result["term_returns"], result["expected_returns"],
                               strict=True)]),
    ]
    stationary = [r for r in policy if r["steps_left"] is None]
    timed = [r for r in policy if r["steps_left"] is not None]
    lines += ["", f"policy: the action of each of {len(stationary)} states (with any number "
                  "of steps left" + (", but those listed below)" if timed else ")"),
              table(*policy_rows(stationary, max_steps))]
    if timed and steps_left:
        lines += ["", f"and with few steps left ({len(timed)} rows):",
                  table(*policy_rows(timed, 0))]
    elif timed:
        lines += [f"states {ranges(r['state'] for r in timed)} act differently in the last "
                  f"{max(r['steps_left'] for r in timed)} steps: --steps-left shows them"]
    model = "the env's own model" if true_model else "the recorded model"
    lines += ["", f"one rollout of it: {len(path)} steps, reached goal: "
                  f"{'yes' if result['reached_goal'] else 'no'}; its rewards are each step's "
                  f"expected reward under {model} "
                  f"(sum {number(result['return'])}), not what one episode pays"]
    return lines


def compose_summary(result: Mapping[str, Any], env: Mapping[str, Any] | None = None,
                    max_steps: int = 50, steps_left: bool = False,
                    dynamics: str = "recorded") -> str:
    """A ``POST /compose`` response as a person reads it: the return and each term's, the
    guarantee, the path by action names (and observations) and as its env's kind draws it
    (a Grid World: the grid), and what the solver ran on. ``env`` is ``GET /envs/{name}``'s
    answer; ``dynamics`` the request's (on the env's own model nothing was recorded, and
    nothing is said to be);
    ``steps_left`` lists a stochastic policy's rows for few steps left."""
    path = result["path"]
    policy = result.get("policy")
    true_model = dynamics == "true"
    lines = [f"{result['env']}: {result['solver']} from state {result['start']}, "
             f"γ = {number(result['gamma'])}, horizon {result['horizon']}" + _objective(result)]
    if policy is None:
        lines += [
            f"return {number(result['return'])}   reached goal: "
            f"{'yes' if result['reached_goal'] else 'no'}   ({len(path)} steps)",
            f"guarantee: {result['guarantee']}",
            "",
            table(["term", "weight", "return"],
                  [[_term_label(t), number(t["weight"]), number(t["return"])]
                   for t in result["term_returns"]]),
        ]
    else:
        lines += _stochastic_lines(result, path, max_steps, steps_left, true_model)
    source = result.get("source")
    if source:
        lines.append(f"policy followed: model {source['model']} ({source['task']}), "
                     f"term {source['term'] + 1}")
    if path:
        headers, rows = path_rows(path, max_steps)
        if policy is not None:
            headers[headers.index("reward")] = "expected reward"
        lines += ["", table(headers, rows)]
    picture = path_picture(env, path)
    if picture is not None:
        lines += ["", picture]
    stats = result["stats"]
    over = "of the env's own model" if true_model else "every term recorded"
    lines += ["", f"graph: {stats['states']} states, {stats['edges']} edges {over}, "
                  f"{stats['left_out']} left out, {stats['conflicts']} conflicts; "
                  f"{stats['total_ms']:.3g} ms "
                  f"({'cached graph' if stats['cache_hit'] else 'graph loaded'})"]
    return "\n".join(lines)


def env_rows(envs: Sequence[Mapping[str, Any]], models: Mapping[str, int]
             ) -> tuple[list[str], list[list[object]]]:
    """``GET /envs`` as a table: one row an env, with how many models it has."""
    return (["name", "kind", "id", "states", "actions", "dynamics", "components", "models"],
            [[e["name"], e.get("kind") or "by hand", (e.get("params") or {}).get("id", ""),
              e["n_states"], e["n_actions"], e["dynamics"],
              ",".join(e.get("reward_names") or []), models.get(e["name"], 0)] for e in envs])


def model_rows(models: Sequence[Mapping[str, Any]], with_env: bool = False
               ) -> tuple[list[str], list[list[object]]]:
    """Models as a table of what tells them apart (and their env's name)."""
    return (["id", *(["env"] if with_env else []), "task", "version", "status", "algorithm",
             "gamma", "edges", "components", "aliases"],
            [[m["id"], *([m["env"]] if with_env else []), m["task"], m["version"], m["status"],
              m["algorithm"], m["gamma"], m["n_edges"], ",".join(m.get("components") or []),
              ",".join(m.get("aliases", []))] for m in models])


def env_summary(env: Mapping[str, Any], models: Sequence[Mapping[str, Any]]) -> str:
    """``GET /envs/{name}`` as a person reads it: where it comes from, its shape, its goals
    (the first few), its reward components, and its models as a table."""
    params = env.get("params") or {}
    kind = _kind(env)
    described = "" if kind is None else kind.describe(params)
    source = " ".join(filter(None, [env.get("kind") or "registered by hand", described]))
    reached = params.get("reachable_states")
    states = f"{env['n_states']} states" + (f" ({reached} reachable)" if reached else "")
    actions = f"{env['n_actions']} actions"
    if env.get("action_names"):
        actions += f": {abbreviated(env['action_names'])}"
    goals = env["goals"]
    lines = [f"{env['name']}: {source}",
             f"{states}; {actions}; dynamics {env['dynamics']}",
             f"start {env['start']}; horizon {env['horizon']}; "
             f"{len(goals)} goal{'' if len(goals) == 1 else 's'}"
             + (f": {abbreviated(goals)}" if goals else ""),
             "reward components: " + (", ".join(env.get("reward_names") or [])
                                      or "none named (a model's task is its reward)")]
    if models:
        lines += ["", f"{len(models)} model{'' if len(models) == 1 else 's'}:",
                  table(*model_rows(models))]
    else:
        lines.append("models: none yet (qstore record --env NAME, or qstore train)")
    return "\n".join(lines)


def problem_text(problem: Mapping[str, Any], width: int = 100) -> str:
    """A refusal as one paragraph: its title and status, its detail, the other field errors
    and the members it names (``field``, ``limit``, …)."""
    status = problem.get("status")
    text = f"{problem.get('title') or 'Refused'}{f' ({status})' if status else ''}: " \
        f"{problem.get('detail') or ''}".rstrip(": ")
    more = [f"{e.get('field')}: {e.get('message')}" for e in (problem.get("errors") or [])[1:]]
    if more:
        text += "; also " + "; ".join(more)
    named = {k: v for k, v in problem.items() if k not in PROBLEM_BODY}
    if named:
        text += " [" + "; ".join(f"{k}: {_member(v)}" for k, v in named.items()) + "]"
    return textwrap.fill(text, width=width, break_on_hyphens=False)


def _member(value: object) -> str:
    if isinstance(value, list) and all(isinstance(v, str | int | float) for v in value):
        return ", ".join(map(str, value))
    return str(value) if isinstance(value, str) else json.dumps(value, separators=(",", ":"))
