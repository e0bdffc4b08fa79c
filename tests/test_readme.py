"""The README is an entrance a newcomer reads in minutes, every command in it runs as written, and `docs/` has an
index of its pages.

Each command of the README's ```bash blocks is checked through its program's own `--help`: a `cotinyvla` verb (and
action) must exist and list every flag the command passes; `lerobot-train` and `lerobot-eval` must list every flag
for the env and policy types the command selects (by `--env.type` / `--policy.type`, in its config file, or a
CoTinyVLA checkpoint by `--policy.path`). Both help texts are made in this process by the programs' own code
(`cli.command_parser`, and LeRobot's `print_scoped_help`, which `lerobot-eval --help` calls once the plugin is
loaded): a process per command costs about 12 s on two cores, and a help text needs neither a GPU nor the Hub, so
the GPU and Hub commands are checked as well.
"""

import argparse
import contextlib
import importlib.util
import io
import os
import re
import runpy
import shlex
import sys
from pathlib import Path

import pytest
import yaml
from lerobot.configs.eval import EvalPipelineConfig
from lerobot.configs.parser import print_scoped_help
from lerobot.configs.policies import PreTrainedConfig
from lerobot.configs.train import TrainPipelineConfig
from lerobot.envs.configs import EnvConfig

from lerobot_cotinyvla import cli

REPOSITORY = Path(__file__).resolve().parents[1]
README = REPOSITORY / "README.md"
DOCS = REPOSITORY / "docs"
README_LIMIT_BYTES = 12 * 1024
LEROBOT_CONFIGS = {"lerobot-train": TrainPipelineConfig, "lerobot-eval": EvalPipelineConfig}
CHOICES = {"env": EnvConfig, "policy": PreTrainedConfig}
PROGRAM_INSIDE = re.compile(r"\$\(which (lerobot-\w+)\)")  # accelerate launch "$(which lerobot-train)" ...


def readme_commands(text: str) -> list[list[str]]:
    """The simple commands of the ```bash blocks, as the shell splits them: continued lines joined, comments
    dropped, a line cut at `&&`."""
    commands = []
    for block in re.findall(r"^```(?:bash|sh|shell)\n(.*?)^```", text, flags=re.S | re.M):
        for line in block.replace("\\\n", " ").splitlines():
            words = shlex.split(line, comments=True)
            while words:
                cut = words.index("&&") if "&&" in words else len(words)
                commands.append(words[:cut])
                words = words[cut + 1 :]
    return commands


def flags(words: list[str]) -> list[str]:
    return [word.partition("=")[0] for word in words if word.startswith("--")]


def options(words: list[str]) -> dict[str, str]:
    return dict(word[2:].split("=", 1) for word in words if word.startswith("--") and "=" in word)


def help_text(run) -> str:
    """What ``run()`` prints before it exits with status 0, as `--help` does."""
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed), pytest.raises(SystemExit) as exit_:
        run()
    assert exit_.value.code in (0, None), printed.getvalue()
    return printed.getvalue()


def assert_listed(command: str, help_: str, passed: list[str]) -> None:
    missing = [flag for flag in passed if not re.search(rf"(?<![\w.-]){re.escape(flag)}(?![\w.-])", help_)]
    assert not missing, f"{command}: its --help lists no {missing}"


def check_cotinyvla(words: list[str]) -> None:
    parser, verbs = cli.command_parser(), []
    while subcommands := [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]:
        verb = words[len(verbs)] if len(words) > len(verbs) else None
        assert verb in subcommands[0].choices, (
            f"cotinyvla {' '.join([*verbs, str(verb)])}: no such verb; cotinyvla has {list(subcommands[0].choices)}"
        )
        verbs.append(verb)
        parser = subcommands[0].choices[verb]
    help_ = help_text(lambda: cli.main([*verbs, "--help"]))
    assert_listed(f"cotinyvla {' '.join(verbs)}", help_, flags(words))


def selected_types(words: list[str]) -> dict[str, str]:
    """``{"env": type, "policy": type}`` as far as the command selects them."""
    given = options(words)
    types = {}
    config = given.get("config_path", "")
    if config.startswith("configs/"):  # the repository's; other paths are files a run writes
        assert (REPOSITORY / config).is_file(), f"--config_path={config}: no such file"
        content = yaml.safe_load((REPOSITORY / config).read_text())
        types |= {field: content[field]["type"] for field in CHOICES if "type" in content.get(field, {})}
    if "policy.path" in given:
        types["policy"] = "cotinyvla"
    types |= {field: given[f"{field}.type"] for field in CHOICES if f"{field}.type" in given}
    for field, chosen in types.items():
        assert chosen in CHOICES[field].get_known_choices(), f"--{field}.type={chosen}: not a registered type"
    return types


def check_lerobot(program: str, words: list[str]) -> None:
    types = selected_types(words)
    scope = [f"--{field}.type={chosen}" for field, chosen in types.items()]
    help_ = help_text(lambda: (print_scoped_help(LEROBOT_CONFIGS[program], scope), sys.exit(0)))
    assert_listed(f"{program} ({', '.join(scope)})", help_, flags(words))
    given = options(words)
    if program == "lerobot-train" and "policy.path" not in given and given.get("resume") != "true":
        # LeRobot refuses to train a new policy that would push to the Hub without a repo id.
        assert "policy.repo_id" in given or given.get("policy.push_to_hub") == "false", f"{words}: no --policy.repo_id"


def check_python(words: list[str], monkeypatch) -> None:
    if words[:2] == ["-m", "pytest"]:
        assert importlib.util.find_spec("pytest")
        return
    script = REPOSITORY / words[0]
    assert script.is_file(), f"{words[0]}: no such script"
    monkeypatch.setattr(sys, "argv", [str(script), "--help"])
    help_ = help_text(lambda: runpy.run_path(str(script), run_name="__main__"))
    assert_listed(words[0], help_, flags(words))


def check(command: list[str], monkeypatch) -> None:
    program, *words = command
    name = Path(program).name
    if name == "cotinyvla":
        check_cotinyvla(words)
    elif name in LEROBOT_CONFIGS:
        check_lerobot(name, words)
    elif name == "accelerate":
        inside = next(i for i, word in enumerate(words) if PROGRAM_INSIDE.fullmatch(word))
        assert words[0] == "launch" and importlib.util.find_spec("accelerate")
        check_lerobot(PROGRAM_INSIDE.fullmatch(words[inside])[1], words[inside + 1 :])
    elif name == "python":
        check_python(words, monkeypatch)
    elif program == ".ci/setup":
        assert os.access(REPOSITORY / program, os.X_OK), f"{program}: not an executable file"
    else:
        raise AssertionError(f"{command}: no check for {program!r}; teach tests/test_readme.py how to run its --help")


def test_the_readme_is_at_most_12_kb():
    assert len(README.read_bytes()) <= README_LIMIT_BYTES


@pytest.mark.parametrize("command", readme_commands(README.read_text()), ids=lambda command: " ".join(command)[:70])
def test_a_readme_command_runs_as_written(command, monkeypatch):
    check(command, monkeypatch)


def test_the_readme_shows_a_command_per_real_use():
    programs = [" ".join(command[:3]) for command in readme_commands(README.read_text())]
    for use in ("cotinyvla demos", "cotinyvla annotate", "lerobot-train", "lerobot-eval", "cotinyvla report"):
        assert any(program.startswith(use) for program in programs), use
    assert any(program.startswith("accelerate launch") for program in programs)


def test_the_docs_index_lists_every_page_once():
    pages = sorted(page.name for page in DOCS.glob("*.md") if page.name != "README.md")
    listed = re.findall(r"^- \[[^]]+\]\(([^)#]+)\)", (DOCS / "README.md").read_text(), flags=re.M)
    assert sorted(listed) == pages


@pytest.mark.parametrize("page", [README, *sorted(DOCS.glob("*.md"))], ids=lambda page: page.name)
def test_every_relative_link_leads_to_a_file(page):
    targets = re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", page.read_text())
    local = [t for t in targets if not re.match(r"[a-z]+:", t)]
    assert [t for t in local if not (page.parent / t).exists()] == []
