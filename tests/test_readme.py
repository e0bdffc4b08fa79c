"""The README is an entrance a newcomer reads in minutes, every command in it parses as written, and `docs/` has
an index of its pages.

No command runs; each is checked as far as its program goes before it starts work. A `cotinyvla` command's verb
(and action) must exist, its arguments must parse with the program's own argparse parser
(`cli.command_parser`: choices, types, positionals) and its --help must list every flag it passes. A
`lerobot-train` or `lerobot-eval` command's arguments must parse into LeRobot's config classes through LeRobot's
own parser (`parser.wrap`, which both programs' mains go through, config files and `--policy.path` included),
and a training's config must pass `TrainPipelineConfig.validate`, the first thing `lerobot-train` does with it;
its --help (LeRobot's `print_scoped_help` for the env and policy types it selects) must list every flag. A path
that an earlier step of the README writes (a `--policy.path` checkpoint, a run's `train_config.json`) is
written by the check from the README's own training command. A script of the repository must list the flags
passed to it in its --help. All of it runs in this process, offline: a process per command costs about 12 s on
two cores, and a parse needs neither a GPU nor the Hub, so the GPU and Hub commands are checked as well.
"""

import argparse
import contextlib
import functools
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
from draccus.wrappers import docstring
from lerobot.configs.eval import EvalPipelineConfig
from lerobot.configs.parser import print_scoped_help, wrap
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


def parsed(command: str, parse):
    """What ``parse()`` returns; the program's own error line when it refuses the arguments (argparse and
    LeRobot's parser print it last, and exit)."""
    errors = io.StringIO()
    try:
        with contextlib.redirect_stderr(errors):
            return parse()
    except SystemExit as exit_:
        raise AssertionError(f"{command}: {(errors.getvalue().strip().splitlines() or [exit_])[-1]}") from None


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
    parsed(f"cotinyvla {' '.join(words)}", lambda: cli.command_parser().parse_args(words))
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


@wrap()
def train_config(cfg: TrainPipelineConfig) -> TrainPipelineConfig:
    cfg.validate()
    return cfg


@wrap()
def eval_config(cfg: EvalPipelineConfig) -> EvalPipelineConfig:
    return cfg


PARSES = {"lerobot-train": train_config, "lerobot-eval": eval_config}


def lerobot_config(program: str, words: list[str], monkeypatch):
    """The config ``program`` would run with: ``words`` through LeRobot's parser, as its main takes them (LeRobot's
    config classes read `--policy.path` and `--config_path` from `sys.argv` too)."""
    with monkeypatch.context() as patch:
        patch.setattr(sys, "argv", [program, *words])
        return parsed(f"{program} {' '.join(words)}", PARSES[program])


def readme_training() -> list[str]:
    """The README's training of a new policy: the run its later commands take the checkpoint of."""
    return next(
        words
        for program, *words in readme_commands(README.read_text())
        if program == "lerobot-train" and not {"policy.path", "resume"} & set(options(words))
    )


def write_earlier_steps(words: list[str], monkeypatch) -> None:
    """Write what ``words`` read that an earlier README step writes, from the README's training: the checkpoint
    a `--policy.path` names (a folder, or the Hub id `cotinyvla push` uploads it to), and the `train_config.json`
    under a run's `--output_dir` that `--config_path` names to resume it."""
    given = options(words)
    config_path = given.get("config_path", "")
    if "policy.path" not in given and (not config_path or config_path.startswith("configs/")):
        return
    training = lerobot_config("lerobot-train", readme_training(), monkeypatch)
    if "policy.path" in given:
        training.policy.save_pretrained(Path(given["policy.path"]))
    if config_path and not config_path.startswith("configs/"):
        output = Path(config_path)
        assert output.is_relative_to(training.output_dir), f"--config_path={config_path}: no README run writes it"
        training.save_pretrained(output.parent)


def check_lerobot(program: str, words: list[str], monkeypatch) -> None:
    types = selected_types(words)
    scope = [f"--{field}.type={chosen}" for field, chosen in types.items()]
    help_ = help_text(lambda: (print_scoped_help(LEROBOT_CONFIGS[program], scope), sys.exit(0)))
    assert_listed(f"{program} ({', '.join(scope)})", help_, flags(words))
    write_earlier_steps(words, monkeypatch)
    config = lerobot_config(program, words, monkeypatch)
    for field, chosen in types.items():
        assert getattr(config, field).type == chosen, f"{program} {words}: --{field}.type parsed as another type"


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
        check_lerobot(name, words, monkeypatch)
    elif name == "accelerate":
        inside = next(i for i, word in enumerate(words) if PROGRAM_INSIDE.fullmatch(word))
        assert words[0] == "launch" and importlib.util.find_spec("accelerate")
        check_lerobot(PROGRAM_INSIDE.fullmatch(words[inside])[1], words[inside + 1 :], monkeypatch)
    elif name == "python":
        check_python(words, monkeypatch)
    elif program == ".ci/setup":
        assert os.access(REPOSITORY / program, os.X_OK), f"{program}: not an executable file"
    else:
        raise AssertionError(f"{command}: no check for {program!r}; teach tests/test_readme.py how to run its --help")


def test_the_readme_is_at_most_12_kb():
    assert len(README.read_bytes()) <= README_LIMIT_BYTES


@pytest.fixture(scope="module", autouse=True)
def field_help_read_once():
    """Draccus reads each field's help from its class's source on every parse, for every registered policy and
    env type (its cache for it is commented out), by far the slowest part of a parse. A field's help depends on
    its class alone: read once, the parses after the first take under a second and parse nothing otherwise."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(docstring, "get_attribute_docstring", functools.cache(docstring.get_attribute_docstring))
        yield


@pytest.fixture
def readme_folder(tmp_path, monkeypatch) -> Path:
    """A folder to run the README's commands from, as the repository root: its `configs/`, and what a run
    writes lands here."""
    (tmp_path / "configs").symlink_to(REPOSITORY / "configs")
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.mark.parametrize("command", readme_commands(README.read_text()), ids=lambda command: " ".join(command)[:70])
def test_a_readme_command_parses_as_written(command, readme_folder, monkeypatch):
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
