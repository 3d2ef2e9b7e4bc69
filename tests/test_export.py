"""Tests for smoothturn.rl.export: the ONNX policies give the TorchScript policies' actions."""
import json
import shutil

import numpy as np
import onnxruntime as ort
import pytest
import torch

from smoothturn import cli
from smoothturn.controllers.policy import ASSETS
from smoothturn.rl.export import ONNX_INPUT, ONNX_OUTPUT, sample_observations

SHIPPED = ("smoothturn", "baseline")


def onnx_vs_torchscript(policy_dir, num=512, seed=1):
    """``(onnx actions, TorchScript actions)`` on random observations, via onnxruntime."""
    script = torch.jit.load(str(policy_dir / "policy.pt"), map_location="cpu").eval()
    obs = sample_observations(script, num, seed)
    obs = np.concatenate([obs, np.zeros_like(obs[:1])])
    session = ort.InferenceSession(str(policy_dir / "policy.onnx"), providers=["CPUExecutionProvider"])
    with torch.inference_mode():
        ref = script(torch.from_numpy(obs)).numpy()
    return session.run([ONNX_OUTPUT], {ONNX_INPUT: obs})[0], ref


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_onnx_policy_matches_torchscript(name):
    d = ASSETS / name
    meta = json.loads((d / "policy.json").read_text())
    session = ort.InferenceSession(str(d / "policy.onnx"), providers=["CPUExecutionProvider"])
    (inp,), (out,) = session.get_inputs(), session.get_outputs()
    assert (inp.name, inp.shape[1], inp.type) == ("obs", meta["obs_dim"], "tensor(float)")
    assert (out.name, out.shape[1]) == ("actions", 12) and isinstance(inp.shape[0], str)  # batch is dynamic
    props = session.get_modelmeta().custom_metadata_map  # policy.json travels with the ONNX file
    assert json.loads(props["obs_layout"]) == meta["obs_layout"] and json.loads(props["kp"]) == meta["kp"]
    a_onnx, a_ts = onnx_vs_torchscript(d)
    assert a_onnx.shape == a_ts.shape == (513, 12)
    np.testing.assert_allclose(a_onnx, a_ts, atol=1e-5, rtol=1e-5)
    one = session.run(None, {"obs": np.zeros((1, meta["obs_dim"]), np.float32)})[0]
    np.testing.assert_allclose(one, a_ts[-1:], atol=1e-5, rtol=1e-5)


@pytest.mark.slow
def test_export_cli_rewrites_policy_onnx(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli, "SUBCOMMAND_MODULES", ("smoothturn.rl.cli",))
    for f in ("policy.pt", "policy.json"):
        shutil.copy(ASSETS / "baseline" / f, tmp_path / f)
    assert cli.main(["export", str(tmp_path)]) == 0
    assert "policy.onnx" in capsys.readouterr().out
    a_onnx, a_ts = onnx_vs_torchscript(tmp_path, num=64)
    np.testing.assert_allclose(a_onnx, a_ts, atol=1e-5, rtol=1e-5)
    assert not list(tmp_path.glob("*.tmp")) and not list(tmp_path.glob("*.data"))  # one self-contained file

    assert cli.main(["export", str(tmp_path / "nothing")]) == 2
    err = capsys.readouterr().err
    assert "expected policy.pt and policy.json" in err and "Traceback" not in err
