"""The README starts with the two commands, and CI runs exactly the README's test command."""
import re

from conftest import REPO


def readme_commands():
    text = (REPO / "README.md").read_text()
    block = re.search(r"```bash\n(.*?)```", text, re.S).group(1)
    return [line.split("#")[0].strip() for line in block.strip().splitlines()]


def test_readme_opens_with_demo_and_test_commands():
    commands = readme_commands()
    assert commands == ["./scripts/demo.sh", "./scripts/test.sh"]
    for command in commands:
        assert (REPO / command).is_file()


def test_ci_runs_the_readme_test_command_and_nothing_else():
    lines = [line.strip() for line in (REPO / ".ci" / "run").read_text().splitlines()
             if line.strip() and not line.lstrip().startswith("#")]
    assert lines[-1] == readme_commands()[1]
    assert all(line.startswith(("set ", "cd ")) for line in lines[:-1])
