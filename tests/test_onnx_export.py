"""`rlnav export --onnx`: onnxruntime and the numpy policy agree on recorded states; the planner drives
the ONNX file as it drives the .rlnav one; bad input is refused in one line, nothing written."""

import json
import subprocess
import sys

import numpy as np
import onnx
import onnxruntime as ort
import pytest
from onnx import TensorProto, helper

from rlnav.agent.model import ModelError, ModelFile
from rlnav.agent.onnx_model import to_onnx
from rlnav.agent.policy import LearnedPolicy, load_policy, read_model
from rlnav.control.core import PlannerCore
from rlnav.sim.env import EnvConfig, NavCore
from tests.conftest import REPO, RLNAV
from tests.test_agent_model import dqn_model

DEFAULT = REPO / "models" / "dqn_default.rlnav"
N_STATES = 10_000


def export(tmp_path, *args):
    return subprocess.run([*RLNAV, "export", *args], cwd=tmp_path, capture_output=True, text=True, timeout=60)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "dqn.onnx"
    p = export(out.parent, "--onnx", "--out", str(out))          # no --model: the shipped default
    assert p.returncode == 0, p.stdout + p.stderr
    assert "wrote" in p.stdout and p.stderr == ""
    return out


def record(model: ModelFile, n: int):
    """``n`` states of drives through the training worlds by ``model``, one action in three random (so
    the states also come from off its own path: near walls, turned away, stalled); and the runs driven."""
    env = NavCore(EnvConfig(scenario="train_stage2", profile=model.profile.name, actions=model.actions.name,
                            encoding=model.encoding, dt=model.dt))
    policy = LearnedPolicy(model)
    rng = np.random.default_rng(0)
    states, seed = [], 0
    try:
        s = env.reset(seed)
        while len(states) < n:
            states.append(s)
            a = policy.act(s)[0] if rng.random() > 1 / 3 else int(rng.integers(env.n_actions))
            s, _, term, trunc, _ = env.step(a)
            if term or trunc or env.steps >= 150:
                seed += 1
                s = env.reset(seed)
    finally:
        env.close()
    return np.array(states, dtype=np.float32), seed


@pytest.fixture(scope="module")
def recorded_states():
    return record(ModelFile.load(DEFAULT), N_STATES)


def test_onnxruntime_and_the_numpy_policy_agree_on_recorded_states(exported, recorded_states):
    states, episodes = recorded_states
    assert states.shape == (N_STATES, 30) and episodes >= 20
    model = ModelFile.load(DEFAULT)
    policy = LearnedPolicy(model)
    sess = ort.InferenceSession(str(exported), providers=["CPUExecutionProvider"])
    (inp,), (out,) = sess.get_inputs(), sess.get_outputs()
    assert (inp.name, inp.shape, out.name, out.shape) == ("state", ["batch", 30], "q", ["batch", 15])
    scale = np.array(json.loads(sess.get_modelmeta().custom_metadata_map["rlnav.network"])["input_scale"],
                     np.float32)
    q_onnx = sess.run(["q"], {"state": states * scale})[0]             # one batch of 10,000
    acts, q_np = zip(*[policy.act(s)[:2] for s in states])             # the policy's own, one by one
    q_np = np.array(q_np)
    assert q_onnx.shape == (N_STATES, 15)
    # 1e-5 of each state's Q scale: float32's own resolution through four layers is ~1e-6 of it (numpy
    # one state at a time and numpy on the batch already differ by that much: summation order)
    err = np.abs(q_onnx - q_np).max(axis=1) / np.maximum(1.0, np.abs(q_np).max(axis=1))
    assert err.max() <= 1e-5, f"max relative difference {err.max():.2e}"
    assert np.array_equal(q_onnx.argmax(axis=1), np.array(acts))
    assert len(set(acts)) >= 5                                      # the states are not all alike
    # a batch of one, as the planner runs it
    np.testing.assert_allclose(sess.run(["q"], {"state": states[:1] * scale})[0][0], q_np[0], rtol=1e-5)


def test_the_onnx_file_carries_what_the_rlnav_file_does(exported):
    a, b = ModelFile.load(DEFAULT), read_model(exported)
    assert b.onnx is not None
    assert (b.agent, b.encoding, b.actions, b.profile, b.reward, b.dt, b.network, b.training, b.seed,
            b.code_version, b.created, b.metrics) == \
           (a.agent, a.encoding, a.actions, a.profile, a.reward, a.dt, a.network, a.training, a.seed,
            a.code_version, a.created, a.metrics)
    for k in a.params:
        assert np.array_equal(a.params[k], b.params[k])
    props = {p.key: p.value for p in onnx.load(str(exported)).metadata_props}
    assert json.loads(props["rlnav.format"]) == "rlnav-onnx"
    assert json.loads(props["rlnav.state_names"]) == a.encoding.names()
    assert json.loads(props["rlnav.actions"])["name"] == "fine"


def test_the_papers_dqn_exports_too(tmp_path):
    src = REPO / "models" / "dqn_paper.rlnav"
    out = tmp_path / "paper.onnx"
    p = export(tmp_path, "--onnx", "--model", str(src), "--out", str(out))
    assert p.returncode == 0, p.stderr
    paper = ModelFile.load(src)
    states, _ = record(paper, 1000)
    assert states.shape[1] == 14 and paper.encoding.quantise
    numpy_policy, onnx_policy = LearnedPolicy(paper), load_policy(out)
    for s in states:
        (a, qa, _), (b, qb, _) = numpy_policy.act(s), onnx_policy.act(s)
        assert a == b
        np.testing.assert_allclose(qb, qa, rtol=1e-5, atol=1e-5)


def test_a_dueling_network_exports_too():
    m = dqn_model(dueling=True)
    states = np.random.default_rng(1).normal(0, 1, (500, m.encoding.dim)).astype(np.float32)
    onnx_policy = load_policy(to_onnx(m))
    np.testing.assert_allclose(onnx_policy._q(states), m.qnet()(states), rtol=1e-5, atol=1e-5)


def test_the_planner_sends_the_same_commands_from_both_files(exported):
    """One drive through scn1b led by the .rlnav planner; the ONNX planner, given the same inputs at
    every step, answers the same command, status included."""
    model = ModelFile.load(DEFAULT)
    env = NavCore(EnvConfig(scenario="scn1b", profile="burger_sim", actions=model.actions.name,
                            encoding=model.encoding, dt=model.dt))
    try:
        env.reset(0)
        cores = [PlannerCore("dqn", env.world.base_profile, model=m,
                             core_params={"control_period": env.cfg.dt, "goal_tolerance": env.scenario.goal_tolerance})
                 for m in (str(DEFAULT), str(exported))]
        assert cores[1].plugin.policy.model.onnx is not None
        for c in cores:
            c.set_plan(env.world.plan, env.world.goals)
        sent, end = [], None
        for _ in range(400):
            a, b = (c.compute(env.world.t, env.pose, env.vel, env.scan) for c in cores)
            assert a == b
            sent.append(a)
            _, _, term, trunc, info = env.step_velocity(a[0], a[1], world_ends_only=True)
            if term or trunc:
                end = info["outcome"]
                break
        assert end == "reached" and len(sent) > 50
        assert len({s[:2] for s in sent}) > 5
    finally:
        env.close()


def test_a_tabular_agent_is_refused_and_nothing_written(tmp_path):
    out = tmp_path / "q.onnx"
    p = export(tmp_path, "--onnx", "--model", str(REPO / "models" / "qlearning_default.rlnav"), "--out", str(out))
    assert p.returncode == 2 and not out.exists() and list(tmp_path.iterdir()) == []
    assert p.stderr.count("\n") == 1 and "needs a dqn model" in p.stderr and "qlearning" in p.stderr


@pytest.mark.parametrize("content", [b"", b"# not a model\n", b"\x08\x07garbage", b"\x84\xa6format"])
def test_a_file_that_is_not_a_model_is_refused_and_nothing_written(tmp_path, content):
    bad = tmp_path / "bad.rlnav"
    bad.write_bytes(content)
    out = tmp_path / "x.onnx"
    p = export(tmp_path, "--onnx", "--model", str(bad), "--out", str(out))
    assert p.returncode == 2 and not out.exists()
    assert p.stderr.count("\n") == 1 and str(bad) in p.stderr and "not" in p.stderr, p.stderr


def test_no_format_named_is_refused(tmp_path):
    p = export(tmp_path, "--out", str(tmp_path / "x.onnx"))
    assert p.returncode == 2 and "--onnx" in p.stderr and list(tmp_path.iterdir()) == []


def test_an_onnx_model_without_rlnav_metadata_is_refused(tmp_path):
    g = helper.make_graph([helper.make_node("Identity", ["x"], ["y"])], "plain",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 30])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 30])])
    f = tmp_path / "plain.onnx"
    onnx.save(helper.make_model(g), str(f))
    with pytest.raises(ModelError, match="without rlnav's metadata"):
        load_policy(f)
    p = subprocess.run([*RLNAV, "planner", "--planner", "dqn", "--model", str(f)], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 2 and "without rlnav's metadata" in p.stderr and p.stderr.count("\n") == 1


@pytest.mark.slow
def test_rlnav_eval_drives_the_onnx_file_as_the_rlnav_file(exported, tmp_path):
    """The planner process (``rlnav planner --model F.onnx`` under ``rlnav eval``) drives the same runs."""
    runs = {}
    for name, m in (("rlnav", DEFAULT), ("onnx", exported)):
        out = tmp_path / f"{name}.json"
        p = subprocess.run([*RLNAV, "eval", "--scenario", "scn1b", "--planner", "dqn", "--model", str(m), "--runs", "2",
                            "--json", str(out)], cwd=REPO, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stdout + p.stderr
        runs[name] = json.loads(out.read_text())["runs"]
    assert [r["trajectory"] for r in runs["rlnav"]] == [r["trajectory"] for r in runs["onnx"]]
    assert all(r["outcome"] == "reached" for r in runs["onnx"])
