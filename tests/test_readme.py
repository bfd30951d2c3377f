"""The README's set-up commands are the project's contract with a fresh machine."""

from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _readme_commands() -> list[str]:
    text = (REPO / "README.md").read_text()
    block = text.split("```bash", 1)[1].split("```", 1)[0]
    return [line.strip() for line in block.strip().splitlines() if line.strip()]


def test_readme_starts_with_two_setup_commands():
    cmds = _readme_commands()
    assert len(cmds) == 2
    assert "thomas-env benchmark" in cmds[0]
    assert "pytest" in cmds[1]
    for c in cmds:
        # the CPU wheel on disk is installed first so no CUDA build is ever resolved
        assert "pip install -q torch==2.13.0" in c
        assert c.index("torch==2.13.0") < c.index("-e ")
    import tomllib

    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    deps = list(meta["dependencies"]) + [d for v in meta["optional-dependencies"].values() for d in v]
    assert not [d for d in deps if d.replace(" ", "").lower().startswith(("pygame>", "pygame=", "pygame<"))
                or d.strip().lower() == "pygame"]


def test_ci_runs_the_readme_test_command():
    ci = (REPO / ".ci" / "run").read_text()
    assert _readme_commands()[1] in ci
