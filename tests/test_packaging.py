"""The built wheel carries the scenario specs: ``gym.make`` works from a fresh venv."""

import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

CHECK = """
import json, gymnasium as gym, ffarm
from importlib import resources
from ffarm.files import data_dir
from ffarm.environments.registration import scenario_names
report = resources.files("ffarm.report")
env = gym.make("FreeFloatingArm-v0")
obs, _ = env.reset(seed=0)
print(json.dumps({"file": ffarm.__file__, "envs": str(data_dir("envs")), "names": scenario_names(),
                  "ee": obs["ee_pos"].tolist(), "version": ffarm.__version__,
                  "report": sorted(f.name for d in ("static", "templates") for f in (report / d).iterdir())}))
"""


def test_wheel_installs_and_makes_the_env(tmp_path):
    dist = tmp_path / "dist"
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(REPO)],
        check=True,
    )
    (wheel,) = dist.glob("ffarm-*.whl")
    target = tmp_path / "venv"
    venv.create(target, with_pip=False)
    python = target / "bin" / "python"
    site = Path(
        subprocess.run(
            [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    )
    # Dependencies come from this interpreter's site-packages, appended after the fresh venv's own
    # (a plain path entry: the editable install's hook in there is not activated).
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target", str(site), str(wheel)], check=True
    )
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    out = subprocess.run([python, "-c", CHECK], check=True, capture_output=True, text=True, cwd=tmp_path, env=env)
    report = json.loads(out.stdout.strip().splitlines()[-1])
    assert report["file"].startswith(str(site))  # the wheel's ffarm, not the source tree
    assert report["envs"].startswith(str(site)) and "paper" in report["names"]
    assert abs(report["ee"][0] - 0.90930) < 1e-5
    assert {"report.js", "report.css", "index.html", "policy.html"} <= set(report["report"])  # ffarm report's files
