"""The README cannot drift: its set-up block, and every command it lists answers --help."""

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def test_readme_starts_with_exactly_two_setup_commands_that_exist():
    block = re.search(r"```bash\n(.*?)```", README, re.S).group(1)
    commands = [line.split("#")[0].strip() for line in block.splitlines() if line.strip()]
    assert commands == ["./run.sh", "./test.sh"]
    for cmd in commands:
        assert (ROOT / cmd).is_file()
    ci_lines = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()]
    assert "./test.sh" in ci_lines  # CI runs the README's own test command line


def test_every_command_in_the_readme_answers_help():
    found = sorted(set(re.findall(r"python -m ([a-z_.]+)(?: (export|soak|run))?", README)))
    assert ("estimator.ideal", "") in found and ("app", "") in found
    script = "\n".join(
        [
            "import runpy, sys",
            "bad = []",
            f"for mod, sub in {found!r}:",
            "    sys.argv = [mod] + ([sub] if sub else []) + ['--help']",
            "    try:",
            "        runpy.run_module(mod, run_name='__main__', alter_sys=True)",
            "    except SystemExit as exc:",
            "        if exc.code not in (0, None):",
            "            bad.append((mod, sub, exc.code))",
            "    else:",
            "        bad.append((mod, sub, 'no exit'))",
            "print('BAD', bad)",
            "sys.exit(1 if bad else 0)",
        ]
    )
    res = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, timeout=300
    )
    assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
