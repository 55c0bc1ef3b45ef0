"""What loading a policy runs: an SB3 zip is loaded without unpickling anything from it
(ffarm.policies.sb3_files); one that would need unpickling is refused naming ``--trust``, which
restores SB3's own loading. The shipped models load without ``--trust``, with the actions SB3's
own loading gives."""

from __future__ import annotations

import base64
import json
import os
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from ffarm import cli
from ffarm.environments.registration import load_scenario
from ffarm.evaluation.rollout import make_env
from ffarm.policies.sb3_files import load_model, safe_custom_objects
from ffarm.policies.sources import load_policy_file, registered_policies, resolve_policy

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = "residual-ppo-tuned"
SCORE = [
    "score",
    "--no-progress",
    "--no-plots",
    "--workers",
    "1",
    "--scenarios",
    "uncertain",
    "--seeds",
    "0",
    "--duration",
    "0.5",
]


class Payload:
    """Unpickling this runs ``touch marker``: what a hostile model file can do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def poisoned(tmp_path: Path, key: str) -> tuple[Path, Path]:
    """A copy of a shipped policy folder whose model's ``data`` holds the payload under ``key``; the folder and the marker."""
    folder, marker = tmp_path / "downloaded", tmp_path / "pwned"
    shutil.copytree(ROOT / "baselines" / SHIPPED, folder)
    source = ROOT / "baselines" / SHIPPED / "model.zip"
    with zipfile.ZipFile(source) as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    data = json.loads(members["data"])
    item = data.get(key, {":type:": "<class 'object'>"})
    data[key] = {**item, ":serialized:": base64.b64encode(pickle.dumps(Payload(marker))).decode()}
    members["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(folder / "model.zip", "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    return folder, marker


def test_a_pickled_payload_is_refused_naming_trust_and_never_runs(tmp_path, capsys):
    folder, marker = poisoned(tmp_path, "evil")
    assert cli.main([*SCORE, "--policies", str(folder), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "holds pickled Python objects that loading would run (evil is a pickled" in err and "--trust" in err
    assert "Traceback" not in err
    assert not marker.exists()


@pytest.mark.parametrize("key", ["policy_class", "observation_space", "action_space", "lr_schedule", "_last_obs"])
def test_a_payload_under_a_key_ffarm_rebuilds_is_never_unpickled(tmp_path, capsys, key):
    folder, marker = poisoned(tmp_path, key)
    assert cli.main([*SCORE, "--policies", str(folder), "--out", str(tmp_path / "o")]) == 0
    assert not marker.exists()


def test_weights_that_are_not_plain_tensors_are_refused(tmp_path, capsys):
    import io

    import torch

    folder, marker = tmp_path / "downloaded", tmp_path / "pwned"
    shutil.copytree(ROOT / "baselines" / SHIPPED, folder)
    with zipfile.ZipFile(ROOT / "baselines" / SHIPPED / "model.zip") as archive:
        members = {name: archive.read(name) for name in archive.namelist()}
    buffer = io.BytesIO()
    torch.save({"weights": Payload(marker)}, buffer)
    members["policy.pth"] = buffer.getvalue()
    with zipfile.ZipFile(folder / "model.zip", "w") as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    assert cli.main([*SCORE, "--policies", str(folder), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "(policy.pth is not plain weights (UnpicklingError" in err and "--trust" in err
    assert not marker.exists()


def test_trust_restores_sb3s_own_loading(tmp_path):
    folder, marker = poisoned(tmp_path, "evil")
    assert cli.main([*SCORE, "--policies", str(folder), "--out", str(tmp_path / "o"), "--trust"]) == 0
    assert marker.exists()  # SB3 unpickled it: what --trust says it does


def test_the_shipped_models_load_without_trust_with_sb3s_own_actions():
    """Every shipped SB3 model: no key needs unpickling, and the model ffarm rebuilds acts as SB3's own load."""
    from ffarm.policies.sources import _sb3_class, detect_algorithm

    models = [load_policy_file(path) for path in registered_policies().values()]
    models = [spec for spec in models if spec.loader == "sb3"]
    assert len(models) >= 3
    rng = np.random.default_rng(0)
    for spec in models:
        resolve_policy(spec.directory.name)  # no --trust needed
        cls = _sb3_class(spec.algorithm or detect_algorithm(spec.model))
        safe, trusted = load_model(cls, spec.model, trust=False), load_model(cls, spec.model, trust=True)
        assert safe.observation_space == trusted.observation_space and safe.action_space == trusted.action_space
        obs = rng.normal(size=(16, *safe.observation_space.shape)).astype(np.float32)
        np.testing.assert_array_equal(
            safe.predict(obs, deterministic=True)[0], trusted.predict(obs, deterministic=True)[0]
        )
    env = make_env(load_scenario("uncertain").kwargs)
    policy, wrapped = resolve_policy(SHIPPED).build(env)
    assert policy.observation_space == wrapped.observation_space


def test_a_class_from_another_package_is_not_imported(tmp_path):
    data = json.loads(zipfile.ZipFile(ROOT / "baselines" / SHIPPED / "model.zip").read("data"))
    data["policy_class"]["__module__"] = "os"
    with pytest.raises(ValueError, match="policy_class is a class of os, not of stable-baselines3"):
        safe_custom_objects(data)


def test_damaged_and_foreign_zips_are_one_line_naming_the_file(tmp_path, capsys):
    folder = tmp_path / "crc"
    shutil.copytree(ROOT / "baselines" / SHIPPED, folder)
    raw = bytearray((folder / "model.zip").read_bytes())
    with zipfile.ZipFile(folder / "model.zip") as archive:
        info = archive.getinfo("policy.pth")
    name_length, extra_length = (
        int.from_bytes(raw[info.header_offset + 26 : info.header_offset + 28], "little"),
        int.from_bytes(raw[info.header_offset + 28 : info.header_offset + 30], "little"),
    )  # the local header's own
    start = info.header_offset + 30 + name_length + extra_length + info.compress_size // 2
    raw[start] ^= 0xFF  # one byte of policy.pth's compressed data: its CRC no longer matches
    (folder / "model.zip").write_bytes(bytes(raw))
    assert cli.main([*SCORE, "--policies", str(folder), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert f"{folder / 'model.zip'} is damaged: policy.pth fails its CRC check" in err and "Traceback" not in err
    garbage = tmp_path / "model.zip"
    garbage.write_bytes(b"not a zip")
    assert cli.main([*SCORE, "--policies", f"PPO:{garbage}", "--out", str(tmp_path / "o2")]) == 2
    assert f"{garbage} is not a zip file" in capsys.readouterr().err
