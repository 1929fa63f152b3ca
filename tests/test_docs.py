"""The README and docs/ as a user meets them: links resolve, the cheap examples run as written,
every command names a real module or script with real flags, every training command composes."""

import importlib.util
import json
import re
import shlex
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

from l2r_jax.training import cli

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
RESULTS = [
    ROOT / "benchmarks" / "results" / "README.md",
    *sorted((ROOT / "benchmarks" / "results").glob("*/README.md")),
]
LINK = re.compile(r"\]\(([^)\s]+)\)")
FENCE = re.compile(r"^```(\w*)\n(.*?)^```$", re.M | re.S)


def code_blocks(path: Path, language: str) -> list[str]:
    return [body for lang, body in FENCE.findall(path.read_text()) if lang == language]


INLINE_COMMAND = re.compile(r"`(python [^`]+)`")


def commands(path: Path) -> list[list[str]]:
    """The shell commands of ``path``'s bash blocks (continuation lines joined, comments dropped,
    ``&&`` chains split) and of its inline code that starts with ``python``."""
    out = []
    text = FENCE.sub("", path.read_text())
    for block in [*code_blocks(path, "bash"), *INLINE_COMMAND.findall(text)]:
        for line in block.replace("\\\n", " ").splitlines():
            for part in line.split("&&"):
                words = shlex.split(part, comments=True)
                if words:
                    out.append(words)
    return out


def test_the_readme_is_a_front_page():
    assert len(README.read_text().splitlines()) <= 250


@pytest.mark.parametrize("path", [README, *DOCS, *RESULTS], ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(path):
    broken = [
        link
        for link in LINK.findall(path.read_text())
        if not re.match(r"[a-z]+:", link)
        and not link.startswith("#")
        and not (path.parent / link.split("#")[0]).exists()
    ]
    assert not broken, f"{path.relative_to(ROOT)}: {broken}"


EXAMPLES = [(path, i, code) for path in [README, *DOCS] for i, code in enumerate(code_blocks(path, "python"))]


@pytest.mark.parametrize("path, i, code", EXAMPLES, ids=[f"{p.name}:{i}" for p, i, _ in EXAMPLES])
def test_every_python_example_runs_as_written(path, i, code, cache_env):
    if "l2r_jax.opensim.reference" in code:
        pytest.importorskip("opensim", reason="the example runs OpenSim: pip install -e '.[reference]'")
    out = subprocess.run(
        [sys.executable, "-c", code], env=cache_env, cwd=ROOT, capture_output=True, text=True
    )
    assert out.returncode == 0, f"{path.name}, python block {i}:\n{out.stderr[-2000:]}"


def test_the_readme_runner_command_runs():
    [runner] = [c for c in commands(README) if c[:3] == ["python", "-m", "l2r_jax.run"]]
    out = subprocess.run([sys.executable, *runner[1:]], cwd=ROOT, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    lines = [json.loads(line) for line in out.stdout.splitlines()]
    assert [r.get("episode") for r in lines[:-1]] == [0, 1] and lines[-1]["summary"] is True


def _documented(pattern: str) -> list[list[str]]:
    return [c for path in [README, *DOCS] for c in commands(path) if re.fullmatch(pattern, " ".join(c[:3]))]


def test_every_documented_training_command_composes():
    runs = [c[2:] for c in _documented(r"python train\.py.*")]
    assert len(runs) >= 5
    for overrides in runs:
        if not any(o.startswith(("resume=", "+resume=", "-")) or "<" in o or "$" in o for o in overrides):
            cli.compose(overrides)  # raises naming a misspelt key or a bad value


def _target(words: list[str]) -> tuple[str, ...]:
    """The program of a documented ``python`` command: ("-m", module) or (script path,)."""
    return ("-m", words[2]) if words[1] == "-m" and len(words) > 2 else (words[1],)


def test_every_documented_module_and_script_exists_and_takes_its_flags():
    documented = [
        c
        for c in _documented(r"python (-m l2r_jax\S*|benchmarks/\S+\.py).*")
        if "$" not in " ".join(c) and "<" not in " ".join(_target(c))
    ]
    flags: dict[tuple[str, ...], set[str]] = {}
    for words in documented:
        flags.setdefault(_target(words), set()).update(w.split("=")[0] for w in words if w.startswith("--"))
    assert len(flags) >= 5

    def help_text(target):
        out = subprocess.run([sys.executable, *target, "--help"], cwd=ROOT, capture_output=True, text=True)
        return target, out.returncode, out.stdout

    for target in flags:
        assert importlib.util.find_spec(target[1]) if target[0] == "-m" else (ROOT / target[0]).is_file(), (
            target
        )
    with ThreadPoolExecutor(4) as pool:
        for target, rc, text in pool.map(help_text, [t for t in flags if flags[t]]):
            assert rc == 0, f"{' '.join(target)} --help failed"
            missing = sorted(f for f in flags[target] if f not in text and f != "--help")
            assert not missing, f"{' '.join(target)} has no {missing}"
