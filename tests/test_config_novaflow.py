"""Config of the external flow sources and the VLM selector: checked up front, wired as written."""

from types import SimpleNamespace

import numpy as np
import pytest

from physflow.cli import main
from physflow.run.config import ConfigError, load_config
from physflow.run.flow_sources import external_source, flow_selector
from physflow.tasks.camera import CameraFrame


def _write(tmp_path, text):
    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowPlaceCup-v1\n" + text)
    return path


def test_artifact_folder_goal_image_and_api_key_are_checked_when_loading(tmp_path, monkeypatch, capsys):
    with pytest.raises(ConfigError, match=r"flow.artifacts: required when flow.source is 'artifacts'"):
        load_config(_write(tmp_path, "flow: {source: artifacts}\n"))
    with pytest.raises(ConfigError, match=r"cfg.yaml: flow.artifacts: .*/gen: not a folder"):
        load_config(_write(tmp_path, "flow: {source: artifacts, artifacts: gen}\n"))
    (tmp_path / "gen" / "seed42").mkdir(parents=True)
    with pytest.raises(ConfigError, match=r"flow.artifacts: .*seed42: no tracker result"):
        load_config(_write(tmp_path, "flow: {source: artifacts, artifacts: gen}\n"))
    with pytest.raises(ConfigError, match=r"flow.novaflow.goal_image: file not found: .*goal.png"):
        load_config(_write(tmp_path, "flow: {source: novaflow, novaflow: {goal_image: goal.png}}\n"))
    with pytest.raises(ConfigError, match=r"flow.source: Input should be 'embedded', 'file', 'novaflow' or 'artifacts'"):
        load_config(_write(tmp_path, "flow: {source: veo}\n"))
    monkeypatch.delenv("PHYSFLOW_TEST_KEY", raising=False)
    vlm = "flow: {selector: vlm, vlm: {api_key_env: PHYSFLOW_TEST_KEY}}\n"
    with pytest.raises(ConfigError, match=r"flow.vlm.api_key_env: the environment variable PHYSFLOW_TEST_KEY is not set"):
        load_config(_write(tmp_path, vlm))
    assert main(["run", str(_write(tmp_path, vlm))]) == 2  # a user error: no traceback, exit 2
    assert "PHYSFLOW_TEST_KEY is not set" in capsys.readouterr().err
    assert load_config(_write(tmp_path, "flow: {selector: vlm, vlm: {api_key_env: null}}\n")).flow.vlm.api_key_env is None


def _frame():
    k = np.array([[200.0, 0, 80.5], [0, 200.0, 60.5], [0, 0, 1]])  # SAPIEN's: pixel centres at +0.5
    w2c = np.eye(4)
    w2c[2, 3] = 1.0
    return CameraFrame("base_camera", np.zeros((120, 160, 3), np.uint8), np.ones((120, 160), np.float32),
                       np.zeros((120, 160), np.int32), k, w2c, np.linalg.inv(w2c))


def test_the_sources_and_the_selector_are_built_as_configured(tmp_path, monkeypatch):
    spec = SimpleNamespace(instruction="place the cup on the saucer", object_name="cup")
    cfg = load_config(_write(tmp_path, "flow: {source: novaflow, fps: 16, novaflow: {host: gpu-box, port: 6000, "
                                       "candidates: 3, timeout: 900, use_veo: true}}\n"))
    src = external_source(cfg, spec, _frame(), tmp_path / "keep")
    assert (src.host, src.port, src.seeds, src.use_veo, src.timeout, src.fps) == ("gpu-box", 6000, [42, 43, 44], True,
                                                                                   900.0, 16.0)
    assert (src.prompt, src.object_prompt, src.save_dir) == ("place the cup on the saucer", "cup.", tmp_path / "keep")
    np.testing.assert_allclose(src.observation.intrinsics[:2, 2], [80.0, 60.0])  # OpenCV's convention
    cfg = load_config(_write(tmp_path, "instruction: put it down\nflow: {source: novaflow, novaflow: "
                                       "{object_prompt: white mug., save: false, seed: 7, candidates: 1}}\n"))
    src = external_source(cfg, spec, _frame(), tmp_path / "keep")
    assert (src.prompt, src.object_prompt, src.save_dir, src.seeds) == ("put it down", "white mug.", None, [7])
    monkeypatch.setenv("PHYSFLOW_TEST_KEY", "sk-123")
    cfg = load_config(_write(tmp_path, "flow: {selector: vlm, vlm: {base_url: 'http://localhost:8000/v1/', "
                                       "model: qwen2.5-vl, api_key_env: PHYSFLOW_TEST_KEY, timeout: 5}}\n"))
    selector = flow_selector(cfg, tmp_path / "images")
    assert (selector.client.url, selector.client.model, selector.client.api_key, selector.client.timeout) == (
        "http://localhost:8000/v1/chat/completions", "qwen2.5-vl", "sk-123", 5.0)
    assert selector.image_dir == tmp_path / "images" / "vlm"
    assert type(flow_selector(load_config(_write(tmp_path, "")))).__name__ == "GeometricSelector"
