"""Query Refinement (app/envs/kinds/query/model.py): states, the documented action rules, rewards
recomputed here from the embeddings, goals, DAG-ness; composing trained models; the CLI worker.

Expected values come from the module's documented definitions, recomputed in this file:
a state is a bitmask over the features; the chosen review is the argmax of the cosine between
the query's and the reviews' embeddings; ``closeness = cos(chosen(s'), t) − cos(chosen(s), t)
(+ bonus on entering a goal)``; ``coverage`` counts the features whose cosine with the chosen
review of ``s'`` reaches the threshold.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from app.core.graph import ModelEdges, build_graph
from app.envs.kinds.query.corpus import Corpus, load_corpus
from app.envs.kinds.query.embeddings import CACHE_DIR_ENV, embed
from app.envs.kinds.query.model import (
    COVERAGE_THRESHOLD,
    DEFAULT_FEATURES,
    GOAL_BONUS,
    GOAL_THRESHOLD,
    MAX_FEATURES,
    build_query,
    features_for,
    query_from_params,
)
from app.rl.agents import TabularConfig, train_tabular
from app.rl.evaluate import full_graph, path_return, train_from_scratch, true_optimum
from app.rl.recorder import EdgeRecorder
from app.sdk.client import Client
from app.solvers.common import Objective
from app.solvers.exact import exact
from tests.helpers import stored_edges

QSTORE = Path(sys.executable).with_name("qstore")
SUM = {"closeness": 1.0, "coverage": 1.0}
CAMERA, WIDE, SHUTTER, DIGITAL, ISO, LIGHT, AFFORDABLE = (1 << i for i in range(7))
ADD, CHANGE = 0, 1
FULL7 = (1 << 7) - 1


@pytest.fixture(scope="module")
def cache(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("qstore-cache")


@pytest.fixture(scope="module")
def env(cache):
    return build_query(cache_dir=cache)


def words(state: int, features=DEFAULT_FEATURES) -> set[str]:
    return {f for i, f in enumerate(features) if state >> i & 1}


# --- states and the action rules -----------------------------------------------------------


def test_states_are_keyword_subsets(env, cache):
    mdp = env.mdp
    assert (mdp.name, mdp.kind, mdp.n_states, mdp.n_actions) == ("query-7", "query", 128, 2)
    assert mdp.action_names == ("add word", "change word")
    assert mdp.start == CAMERA and env.query(mdp.start) == "Camera"
    assert env.query(CAMERA | WIDE | ISO) == "Camera Wide Lens ISO"
    assert mdp.horizon == 14 and set(mdp.tasks) == {"closeness", "coverage"}
    assert env.review(0) is None and env.similarity[0] == 0.0 and env.coverage(0) == 0
    for n in (8, 11):
        big = build_query(features=features_for(n), actions="per-keyword", cache_dir=cache).mdp
        assert (big.n_states, big.n_actions) == (2**n, n) and big.name == f"query-{n}-pk"
    assert features_for(11)[7:] == ("Battery", "Zoom", "Autofocus", "Video")
    with pytest.raises(ValueError, match=r"1\.\.11"):
        build_query(features=[f"kw{i}" for i in range(MAX_FEATURES + 1)], cache_dir=cache)
    with pytest.raises(ValueError, match="distinct"):
        build_query(features=["Camera", "camera"], cache_dir=cache)


def next_keyword(state: int, n: int, wrap: bool) -> int | None:
    """The documented rule, written again: the first keyword after the query's last one that
    it lacks, wrapping around (or, without wrap-around, only the one right after it)."""
    last = max((i for i in range(n) if state >> i & 1), default=-1)
    order = range(last + 1, last + 1 + n) if wrap else range(last + 1, n)
    for i in order:
        if not state >> (i % n) & 1:
            return i % n
    return None


@pytest.mark.parametrize("wrap", [True, False])
def test_add_and_change_follow_the_documented_rule(cache, wrap):
    env = build_query(wrap=wrap, cache_dir=cache)
    mdp, n = env.mdp, 7
    for s in range(mdp.n_states):
        if mdp.is_goal(s):
            assert (mdp.next_state[s] == -1).all()  # goals are absorbing
            continue
        j = next_keyword(s, n, wrap)
        add = -1 if j is None else s | 1 << j
        last = max((i for i in range(n) if s >> i & 1), default=-1)
        change = -1 if j is None or s == 0 else (s & ~(1 << last)) | 1 << j
        assert mdp.next_state[s].tolist() == [add, change], s
    assert (mdp.next_state != np.arange(mdp.n_states)[:, None]).all()  # never a self-loop


def test_examples_of_the_rules(env, cache):
    nxt = env.mdp.next_state
    assert nxt[CAMERA, ADD] == CAMERA | WIDE
    assert nxt[CAMERA, CHANGE] == WIDE
    assert nxt[AFFORDABLE, CHANGE] == CAMERA  # wraps around: a cycle Camera → … → Camera
    assert nxt[CAMERA | AFFORDABLE, ADD] == CAMERA | WIDE | AFFORDABLE
    assert nxt[CAMERA | AFFORDABLE, CHANGE] == CAMERA | WIDE
    assert nxt[FULL7].tolist() == [-1, -1]
    fwd = build_query(wrap=False, cache_dir=cache).mdp.next_state
    assert fwd[AFFORDABLE].tolist() == [-1, -1] and fwd[ISO].tolist() == [ISO | LIGHT, LIGHT]


def test_per_keyword_and_add_only(cache):
    pk = build_query(actions="per-keyword", cache_dir=cache).mdp
    add = build_query(actions="add-only", cache_dir=cache).mdp
    assert pk.action_names[4] == "toggle ISO" and add.action_names[4] == "add ISO"
    for s in range(1, 128):
        for i in range(7):
            toggled = s ^ (1 << i)
            if not pk.is_goal(s):
                assert pk.next_state[s, i] == (toggled if toggled else -1)
            if not add.is_goal(s):
                assert add.next_state[s, i] == (-1 if s >> i & 1 else s | 1 << i)


def test_the_dag_flag(cache):
    """add-only and add-change without wrap-around only ever raise the bitmask: DAGs; change
    with wrap-around and toggles come back: cycles. The flag agrees with the graph's."""
    for kwargs, dag in [({"actions": "add-only"}, True), ({"wrap": False}, True),
                        ({}, False), ({"actions": "per-keyword"}, False)]:
        mdp = build_query(cache_dir=cache, **kwargs).mdp
        assert mdp.params["is_dag"] is dag, kwargs
        assert full_graph(mdp, ["closeness"]).is_dag is dag, kwargs
        if dag:
            s, a = np.nonzero(mdp.valid)
            assert (mdp.next_state[s, a] > s).all()


# --- rewards, recomputed from the embeddings -------------------------------------------------


def recompute(cache, features=DEFAULT_FEATURES, corpus=None):
    """The chosen review, the similarity to the target and the coverage of every state,
    computed here from the embeddings (the env's embedding call, so the same vectors)."""
    corpus = corpus or load_corpus()
    n = len(features)
    queries = [" ".join(f for i, f in enumerate(features) if s >> i & 1) for s in range(1, 2**n)]
    emb = embed(corpus, [*features, *queries], "tfidf", fit_extra=features, cache_dir=cache)
    reviews, feats, qs = emb.documents, emb.texts[:n], emb.texts[n:]
    return corpus, reviews, feats, qs


def test_the_chosen_review_and_the_target(env, cache):
    corpus, reviews, _, qs = recompute(cache)
    for s in (CAMERA, CAMERA | ISO, WIDE | LIGHT | AFFORDABLE, FULL7):
        sims = [float(reviews[j] @ qs[s - 1]) for j in range(len(corpus))]
        assert env.chosen[s] == int(np.argmax(sims))
    # the default target: the most-reviewed product's medoid review
    target = env.target_review
    assert target.asin == "B00FALC024" and env.mdp.params["target_asin"] == "B00FALC024"
    members = [j for j, r in enumerate(corpus.reviews) if r.asin == target.asin]
    totals = {j: sum(float(reviews[j] @ reviews[k]) for k in members) for j in members}
    assert env.target == max(totals, key=lambda j: totals[j])


def test_rewards_match_their_definitions(env, cache):
    _, reviews, feats, qs = recompute(cache)
    mdp, t = env.mdp, reviews[env.target]
    goal_th, cover_th = GOAL_THRESHOLD["tfidf"], COVERAGE_THRESHOLD["tfidf"]

    def chosen(s):
        return None if s == 0 else reviews[int(np.argmax(reviews @ qs[s - 1]))]

    def cos_target(s):
        r = chosen(s)
        return 0.0 if r is None else float(r @ t)

    def coverage(s):
        r = chosen(s)
        return 0 if r is None else sum(float(r @ f) >= cover_th for f in feats)

    checked = 0
    for s in range(mdp.n_states):
        for a in range(mdp.n_actions):
            s2 = int(mdp.next_state[s, a])
            if s2 < 0:
                assert mdp.rewards["closeness"][s, a] == mdp.rewards["coverage"][s, a] == 0
                continue
            bonus = GOAL_BONUS if cos_target(s2) >= goal_th else 0.0
            assert mdp.rewards["closeness"][s, a] == pytest.approx(
                cos_target(s2) - cos_target(s) + bonus, abs=1e-12)
            assert mdp.rewards["coverage"][s, a] == coverage(s2)
            checked += 1
    assert checked == int(mdp.valid.sum()) > 200
    # getting closer is positive (the paper's formula has the other sign): entering a goal
    # raises the similarity to the target, and some moves lower it
    s, a = np.nonzero(mdp.valid)
    into_goal = np.isin(mdp.next_state[s, a], mdp.goals)
    gain = mdp.rewards["closeness"][s, a]
    assert into_goal.any() and (gain[into_goal] > GOAL_BONUS).all()
    assert (gain[~into_goal] < 0).any() and (gain[~into_goal] > 0).any()
    # and some transitions cover several features, though no TF-IDF feature-review cosine
    # reaches the paper's 0.5 (why the TF-IDF coverage threshold is lower)
    assert mdp.rewards["coverage"].max() >= 3
    assert float((reviews @ feats.T).max()) < 0.5 <= COVERAGE_THRESHOLD["minilm"]


def test_a_task_episode_in_the_gymnasium_env(env):
    gym_env = pytest.importorskip("app.rl.gym_env")
    task = gym_env.TabularEnv(env.mdp, env.mdp.rewards["closeness"], reward_scale=1.0)
    s, _ = task.reset(seed=1)
    assert s == CAMERA
    s2, r, terminated, truncated, _ = task.step(ADD)
    assert s2 == CAMERA | WIDE and not terminated and not truncated
    assert r == pytest.approx(env.similarity[s2] - env.similarity[CAMERA])
    assert task.step(-1)[4]["invalid"]  # out of range: a no-op


# --- goals --------------------------------------------------------------------------------


def test_goals_exist_a_few_steps_away_and_are_reachable(env, cache):
    mdp = env.mdp
    goals = mdp.goals.tolist()
    assert 1 <= len(goals) <= 16 and mdp.start not in goals
    assert mdp.params["n_goals"] == len(goals)
    for g in goals:
        assert env.similarity[g] >= GOAL_THRESHOLD["tfidf"]
        assert env.review(g).asin == "B00FALC024"  # a review of the target camera
    # every other product's reviews stay below the threshold: goals mean "the target camera"
    corpus, reviews, _, _ = recompute(cache)
    others = [j for j, r in enumerate(corpus.reviews) if r.asin != "B00FALC024"]
    assert float((reviews[others] @ reviews[env.target]).max()) < GOAL_THRESHOLD["tfidf"]

    closeness = true_optimum(mdp, {"closeness": 1.0})
    assert closeness.reached_goal and 2 <= len(closeness.edges) <= mdp.horizon
    # closeness telescopes: cos(goal) − cos(start) + bonus, whichever goal-ending path
    end = int(closeness.states[-1])
    assert closeness.ret == pytest.approx(env.similarity[end] - env.similarity[mdp.start]
                                          + GOAL_BONUS)
    both = true_optimum(mdp, SUM)
    assert both.reached_goal and np.isfinite(both.ret)
    assert path_return(mdp, both.states.tolist(), both.actions.tolist(), SUM) == pytest.approx(
        both.ret)


def test_no_goal_or_a_goal_start_is_a_clear_error(cache):
    with pytest.raises(ValueError, match="no goal"):
        build_query(goal_threshold=1.01, cache_dir=cache)
    with pytest.raises(ValueError, match="already a goal"):
        build_query(goal_threshold=0.0, cache_dir=cache)
    with pytest.raises(ValueError, match="out of range"):
        build_query(target=10_000, cache_dir=cache)
    with pytest.raises(ValueError, match="no review of a product"):
        build_query(target="NOPE", cache_dir=cache)


# --- params, names, another corpus -----------------------------------------------------------


def test_params_are_json_and_rebuild_the_env(env, cache):
    params = json.loads(json.dumps(dict(env.mdp.params)))
    assert params["features"] == list(DEFAULT_FEATURES) and params["corpus"] is None
    assert params["actions"] == "add-change" and params["is_dag"] is False
    again = query_from_params(params, cache_dir=cache).mdp
    assert again.name == env.mdp.name
    assert np.array_equal(again.next_state, env.mdp.next_state)
    assert np.array_equal(again.goals, env.mdp.goals)
    for task in env.mdp.tasks:
        assert np.array_equal(again.rewards[task], env.mdp.rewards[task])
    with pytest.raises(ValueError, match="not the one"):
        query_from_params({**params, "corpus_digest": "0" * 64}, cache_dir=cache)


def test_names_tell_settings_apart(cache):
    names = {
        build_query(cache_dir=cache).mdp.name,
        build_query(actions="add-only", cache_dir=cache).mdp.name,
        build_query(wrap=False, cache_dir=cache).mdp.name,
        build_query(goal_threshold=0.3, cache_dir=cache).mdp.name,
        build_query(coverage_threshold=0.15, cache_dir=cache).mdp.name,
        build_query(features=["Camera", *DEFAULT_FEATURES[1:][::-1]], cache_dir=cache).mdp.name,
    }
    assert len(names) == 6
    assert {"query-7", "query-7-add", "query-7-fwd"} <= names
    # the defaults spelled out are the defaults
    assert build_query(goal_threshold=0.35, target="B00FALC024",
                       cache_dir=cache).mdp.name == "query-7"


def test_any_corpus_file_and_target(tmp_path, cache):
    reviews = load_corpus().reviews
    small = Corpus.from_reviews(reviews[:150])
    path = tmp_path / "mine.jsonl"
    path.write_text("".join(json.dumps(r.to_json()) + "\n" for r in small.reviews))
    env = build_query(corpus=path, target="B00KEST700", goal_threshold=0.3, cache_dir=cache)
    assert env.target_review.asin == "B00KEST700" and len(env.corpus) == 150
    assert env.mdp.params["corpus"] == str(path) and env.mdp.name.startswith("query-7-")
    assert env.mdp.name != "query-7"
    by_index = build_query(corpus=small, target=env.target, goal_threshold=0.3,
                           cache_dir=cache)
    assert np.array_equal(by_index.mdp.next_state, env.mdp.next_state)


# --- composing trained models ----------------------------------------------------------------

# The paper's ε decay (0.99 an episode) leaves each source with ~75% of the edges in reach and
# the pair sharing ~60%, and a composition can only use edges both recorded; a slower decay
# explores them (see qstore_lab/demo.py).
CONFIG = {"episodes": 1000, "epsilon_decay": 0.998}


def trained_edges(mdp, task: str, seed: int) -> ModelEdges:
    config = TabularConfig(seed=seed, **CONFIG)
    recorder = EdgeRecorder(mdp.n_states, mdp.n_actions)
    q = train_tabular(mdp, mdp.rewards[task], config, recorder)
    b = recorder.all_edges(q)
    return ModelEdges(b.src, b.action, b.dst, b.q, b.reward, b.visits, config.gamma)


@pytest.mark.parametrize("kwargs", [{}, {"actions": "add-only"}, {"actions": "per-keyword"}])
def test_composing_trained_models_beats_training_from_scratch(cache, kwargs):
    mdp = build_query(cache_dir=cache, **kwargs).mdp
    terms = [trained_edges(mdp, task, seed) for seed, task in enumerate(SUM)]
    graph = build_graph(terms, mdp.n_actions, mdp.start, mdp.goals)
    assert graph.is_dag is mdp.params["is_dag"]
    composed = exact(graph, Objective(weights=(1.0, 1.0), goals=mdp.goals, horizon=mdp.horizon))
    scratch = train_from_scratch(mdp, SUM, TabularConfig(seed=0, **CONFIG))
    optimum = true_optimum(mdp, SUM)
    assert composed.reached_goal
    assert composed.ret >= scratch.ret - 1e-9
    assert composed.ret <= optimum.ret + 1e-9
    # the composed path is a real path of the env, scored by the env's own rewards
    assert path_return(mdp, composed.states.tolist(), composed.actions.tolist(), SUM) == (
        pytest.approx(composed.ret))


# --- the CLI worker against a live server ----------------------------------------------------


def test_cli_worker_on_query(server, cache):
    completed = subprocess.run(
        [str(QSTORE), "train", "--json", "--env", "query", "--server", server.base_url, "--task",
         "coverage", "--episodes", "60", "--no-progress"],
        capture_output=True, text=True, timeout=120, check=False,
        env={**os.environ, CACHE_DIR_ENV: str(cache)},
    )
    assert completed.returncode == 0, completed.stderr
    model = json.loads(completed.stdout)
    assert model["status"] == "ready" and model["env"] == "query-7"
    assert model["task"] == "coverage" and model["n_edges"] > 0
    rows = stored_edges(server.database_url, model["id"])
    assert len(rows) == model["n_edges"]
    mdp = build_query(cache_dir=cache).mdp
    for src, action, dst, _q, reward, visits in rows:
        assert mdp.next_state[src, action] == dst and visits > 0
        assert reward == pytest.approx(mdp.rewards["coverage"][src, action])
    with Client(server.base_url) as client:
        stored = client.request("GET", "/envs/query-7")
    assert stored["kind"] == "query" and stored["n_states"] == 128
    assert stored["goals"] == mdp.goals.tolist() and stored["start"] == CAMERA
    assert stored["params"]["is_dag"] is False and stored["params"]["actions"] == "add-change"


def test_cli_rejects_bad_query_settings(cache):
    completed = subprocess.run(
        [str(QSTORE), "train", "--env", "query", "--server", "http://127.0.0.1:9", "--task",
         "coverage", "--goal-threshold", "2"],
        capture_output=True, text=True, timeout=60, check=False,
        env={**os.environ, CACHE_DIR_ENV: str(cache)},
    )
    assert completed.returncode != 0 and "no goal" in completed.stderr


def test_the_query_demo(tmp_path, cache, monkeypatch, capsys):
    """``qstore demo --env query``: serves, trains, composes over HTTP, prints the refinement."""
    from qstore_lab.demo import run_query_demo

    monkeypatch.setenv(CACHE_DIR_ENV, str(cache))
    run_query_demo(out_dir=str(tmp_path), episodes=400)
    out = capsys.readouterr().out
    assert "Query Refinement query-7" in out and "target review #" in out
    assert "  0. query “Camera”" in out and "← goal" in out
    for line in ("composed return (exact, closeness + coverage)", "true optimum of the env",
                 "training from scratch on the sum", "speed-up"):
        assert line in out
    transcript = (tmp_path / "demo-query.txt").read_text(encoding="utf-8")
    assert transcript.splitlines()[0] == "  0. query “Camera”"
    assert "[B00FALC024]" in transcript.splitlines()[-2]  # the goal's review: the target camera
