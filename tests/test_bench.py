"""``ffarm bench`` runs and reports every row (a smoke test: no speed is asserted here)."""

from ffarm import cli


def test_bench_writes_its_table(tmp_path, capsys):
    out = tmp_path / "bench.md"
    assert cli.main(["bench", "--num-envs", "8", "--seconds", "0.01", "--repeats", "1", "--no-compile", "--out", str(out)]) == 0
    text = out.read_text()
    assert text in capsys.readouterr().out
    for row in ("FreeFloatingArm-v0 (single, default accuracy)", "Pendulum-v1 (single)", "Reacher-v5",
                "FreeFloatingArm-v0 vector, N=8", "CartPoleVectorEnv, N=8", "batched DSC + plant, N=8",
                "SB3 residual VecEnv (env and DSC batched), N=8"):
        assert row in text
    assert "| FreeFloatingArm-v0 vector, N=8 | CartPoleVectorEnv, N=8 |" in text
    assert "| SB3 residual VecEnv (env and DSC batched), N=8 | SB3 DummyVecEnv of ResidualWrapper envs, N=8 |" in text
    assert "CPU:" in text and "Load average" in text
