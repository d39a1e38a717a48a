"""The model file: round trip, refusal of bad ones (never half-loaded), numpy inference without torch."""

import math
import subprocess
import sys

import numpy as np
import pytest

from rlnav.agent.actions import ActionSet
from rlnav.agent.encoding import EncodingConfig, Encoder
from rlnav.agent.model import ModelError, ModelFile, NetworkSpec
from rlnav.agent.policy import load_policy
from rlnav.messages import Scan
from rlnav.profile import PROFILES
from tests.conftest import REPO


def dqn_model(dueling=False, seed=0, enc=EncodingConfig()):
    net = NetworkSpec(dueling=dueling)
    rng = np.random.default_rng(seed)
    params = {k: rng.normal(0, 0.3, s).astype(np.float32) for k, s in net.shapes(enc.dim, 3).items()}
    return ModelFile("dqn", enc, ActionSet.named("paper"), PROFILES["burger_sim"], network=net, params=params,
                     training={"lr": 1e-3}, seed=seed)


def empty_scan(n=360, span=2 * math.pi):
    return Scan(stamp=0.0, angle_min=-math.pi, angle_increment=span / n, range_min=0.12, range_max=3.5,
                ranges=np.full(n, np.inf, dtype=np.float32))


def test_round_trip_keeps_everything():
    m = dqn_model(dueling=True)
    b = m.to_bytes()
    m2 = ModelFile.from_bytes(b)
    assert m2.agent == "dqn" and m2.encoding == m.encoding and m2.actions == m.actions
    assert m2.profile == m.profile and m2.network.dueling and m2.training == {"lr": 1e-3}
    assert m2.code_version.startswith("rlnav ")
    for k in m.params:
        assert np.array_equal(m.params[k], m2.params[k])
    assert "14-64-128-32-3 relu dueling" in m2.describe()


@pytest.mark.parametrize("cut", [0, 1, 20, 200, -1])
def test_truncated_file_is_refused(cut):
    b = dqn_model().to_bytes()
    with pytest.raises(ModelError, match="truncated|not a model|not an rlnav"):
        ModelFile.from_bytes(b[:cut] if cut >= 0 else b[:-1])


def test_altered_file_is_refused():
    b = bytearray(dqn_model().to_bytes())
    b[len(b) // 2] ^= 0xFF
    with pytest.raises(ModelError, match="digest|truncated|not"):
        ModelFile.from_bytes(bytes(b))


def test_layer_shapes_must_fit_the_encoding_and_actions():
    m = dqn_model()
    m.params["fc0.weight"] = np.zeros((64, 16), np.float32)   # built for a 16-value state
    with pytest.raises(ModelError, match=r"fc0.weight has shape \[64, 16\].*needs \[64, 14\]"):
        m.validate()
    m = dqn_model()
    m.actions = ActionSet.named("fine")                       # 15 actions, 3 outputs
    with pytest.raises(ModelError, match="out.weight"):
        m.to_bytes()


def test_wrong_agent_missing_file_and_format_version():
    b = dqn_model().to_bytes()
    with pytest.raises(ModelError, match="qlearning planner needs"):
        load_policy(b, expect_agent="qlearning")
    with pytest.raises(ModelError, match="cannot read"):
        load_policy("/nonexistent/model.rlnav")
    import msgpack
    env = msgpack.unpackb(b)
    env["format_version"] = 99
    with pytest.raises(ModelError, match="format version 99"):
        ModelFile.from_bytes(msgpack.packb(env))


def test_numpy_forward_matches_torch():
    torch = pytest.importorskip("torch")
    from rlnav.agent.dqn import QNetwork
    for dueling in (False, True):
        m = dqn_model(dueling=dueling)
        scale = Encoder(m.encoding).scale
        net = QNetwork(14, 3, m.network, scale)
        net.load_numpy(m.params)
        x = np.random.default_rng(1).uniform(0, 3, (5, 14)).astype(np.float32)
        with torch.no_grad():
            want = net(torch.from_numpy(x)).numpy()
        assert np.allclose(m.qnet()(x), want, atol=1e-5)
        assert np.allclose(m.qnet()(x[0]), want[0], atol=1e-5)
        assert set(net.named_numpy()) == set(m.params)


def test_policy_commands_scaled_actions_and_refuses_a_partial_lidar():
    m = dqn_model()
    pol = load_policy(m.to_bytes(), profile=PROFILES["turtlebot3_burger"])
    pol.reset(np.array([[0.0, 0.0], [5.0, 0.0]]), [(5.0, 0.0)])
    v, w = pol.command((0.0, 0.0, 0.0), (0.0, 0.0), empty_scan())
    assert (round(v, 6), round(w, 6)) in {tuple(np.round(a, 6)) for a in pol.actions}
    assert max(pol.actions[:, 0]) == pytest.approx(0.22)
    assert pol.last["action"] in (0, 1, 2) and len(pol.last["q"]) == 3
    with pytest.raises(ModelError, match="360-degree"):
        pol.command((0.0, 0.0, 0.0), (0.0, 0.0), empty_scan(270, math.radians(270)))


def test_policy_update_refuses_other_shapes_and_keeps_the_old_weights():
    pol = load_policy(dqn_model())
    old = pol.model
    with pytest.raises(ModelError, match="do not match"):
        pol.update(dqn_model(dueling=True).to_bytes())
    assert pol.model is old
    pol.update(dqn_model(seed=5).to_bytes())
    assert pol.model.seed == 5


def test_qlearning_model_round_trip_and_unknown_states():
    enc = EncodingConfig()
    keys = np.zeros((2, 14), np.int16)
    keys[1, 1] = 3
    vals = np.array([[0.0, 1.0, 0.0], [2.0, 0.0, 0.0]], np.float32)
    m = ModelFile("qlearning", enc, ActionSet.named("paper"), PROFILES["burger_sim"], qkeys=keys, qvalues=vals)
    pol = load_policy(m.to_bytes(), expect_agent="qlearning")
    state = np.zeros(14, np.float32)
    assert pol.act(state)[0] == 1
    state[1] = 0.6                     # bin 3 of 0.2 m
    assert pol.act(state)[0] == 0
    state[1] = 1.0                     # never seen (bin 5): acts as in the nearest seen state, bin 3
    a, q, known = pol.act(state)
    assert (a, known) == (0, False) and q.tolist() == [2.0, 0.0, 0.0]
    state[1] = 0.2                     # bin 1: nearest is bin 0
    assert pol.act(state)[0] == 1
    state[1], state[5] = 0.6, 1.0      # same angle and distance bins as the second state, a sector differs
    assert pol.act(state)[:1] == (0,) and pol.act(state)[2] is False


def test_inference_path_does_not_import_torch(tmp_path):
    p = tmp_path / "m.rlnav"
    dqn_model().save(p)
    code = ("import sys, math, numpy as np\n"
            "from rlnav.agent.policy import load_policy\n"
            "from rlnav.messages import Scan\n"
            f"pol = load_policy({str(p)!r})\n"
            "pol.reset(np.array([[0.0, 0.0], [5.0, 0.0]]))\n"
            "s = Scan(0.0, -math.pi, 2 * math.pi / 360, 0.12, 3.5, np.full(360, np.inf, np.float32))\n"
            "print(pol.command((0, 0, 0), (0, 0), s))\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n")
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_model_file_describes_itself_from_the_command_line(tmp_path):
    p = tmp_path / "m.rlnav"
    dqn_model().save(p)
    r = subprocess.run([sys.executable, "-m", "rlnav.agent.model", str(p)], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 0 and "paper: (1 m/s, 0 rad/s)" in r.stdout and "angle, path_distance" in r.stdout
    p.write_bytes(p.read_bytes()[:100])
    r = subprocess.run([sys.executable, "-m", "rlnav.agent.model", str(p)], cwd=REPO, capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 1 and "refused" in r.stderr
