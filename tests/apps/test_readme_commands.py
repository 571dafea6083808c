"""The README never lies about commands: every ``cdmp ...`` line of its code blocks (and every
inline ``cdmp ...`` span that gives arguments) parses with the command's own argparse parser,
the flags it uses are in that command's ``--help`` (a span that only names a command: that
its ``--help`` works), and every operator command the client knows is a ``cdmp`` command."""

from __future__ import annotations

import argparse
import importlib.util
import re
import shlex
from pathlib import Path

import pytest

from cdmp.apps import cli
from controller import client

README = Path(__file__).resolve().parents[2] / "README.md"
_FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.M | re.S)
_PLACEHOLDER = re.compile(r"^[A-Z][A-Z0-9_]*$")  # N, DIR, FILE: a value the reader supplies


def _readme_lines() -> list[str]:
    """Every command line: code-block lines that start with ``cdmp `` (comments cut) and
    inline code spans that do; a span with ``<...>`` is a pattern, not a command."""
    text = README.read_text()
    lines = []
    for block in _FENCE.findall(text):
        for raw in block.splitlines():
            line = raw.split(" #", 1)[0].strip()
            if line.startswith("cdmp "):
                lines.append(line)
    prose = _FENCE.sub("", text)
    lines += [s for s in re.findall(r"`(cdmp [^`]+)`", prose) if "<" not in s]
    return lines


def _argv(line: str) -> list[list[str]]:
    """The argument vectors a README line stands for: ``[--flag VALUE]`` written out,
    ``VALUE`` placeholders after a flag filled in, ``a|b`` alternatives each on its own."""
    tokens = [t.strip("[]") for t in shlex.split(line)[1:]]
    tokens = [t for t in tokens if t and t != "..."]
    for i, t in enumerate(tokens):
        if i and tokens[i - 1].startswith("--") and _PLACEHOLDER.match(t):
            tokens[i] = "1"
    if tokens and "|" in tokens[0]:
        return [[alt, *tokens[1:]] for alt in tokens[0].split("|")]
    return [tokens]


def _depth(argv) -> int:
    """How many words name the command: ``bench bus`` two, the others one."""
    return 2 if argv[0] == "bench" else 1


LINES = _readme_lines()
ARGVS = sorted({tuple(a) for line in LINES for a in _argv(line)})


class _Parsed(Exception):
    def __init__(self, namespace: argparse.Namespace) -> None:
        super().__init__(namespace)
        self.namespace = namespace


def _parse(monkeypatch, capsys, argv: list[str]) -> argparse.Namespace:
    """Run ``cdmp ARGV`` until the command's own parser has parsed it (nothing runs after)."""
    original = argparse.ArgumentParser.parse_args

    def parse_args(self, args=None, namespace=None):
        raise _Parsed(original(self, args, namespace))

    monkeypatch.setattr(argparse.ArgumentParser, "parse_args", parse_args)
    try:
        cli.main(list(argv))
    except _Parsed as parsed:
        return parsed.namespace
    except SystemExit as e:
        pytest.fail(f"`cdmp {' '.join(argv)}` does not parse (exit {e.code}): "
                    f"{capsys.readouterr().err.strip()}")
    finally:
        monkeypatch.setattr(argparse.ArgumentParser, "parse_args", original)
    pytest.fail(f"`cdmp {' '.join(argv)}` never reached its command's parser")


def _help(capsys, argv: list[str]) -> str:
    """What ``cdmp ARGV --help`` prints (it must exit 0)."""
    with pytest.raises(SystemExit) as e:
        cli.main([*argv, "--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0, f"`cdmp {' '.join(argv)} --help` exited {e.value.code}"
    assert out.startswith("usage:"), out
    return out


def test_the_readme_has_command_lines_to_check():
    assert len(LINES) >= 20, LINES
    commands = {a[0] for a in ARGVS}
    assert {"launch", "goal", "pause", "resume", "skip", "abort", "ack", "telemetry",
            "bench"} <= commands, commands


@pytest.mark.parametrize("argv", ARGVS, ids=" ".join)
def test_each_readme_command_parses_and_its_flags_are_in_its_help(argv, monkeypatch, capsys):
    argv = list(argv)
    assert argv[0] in cli.COMMANDS or argv[0] == "bench", f"no command {argv[0]!r}"
    depth = _depth(argv)
    if len(argv) > depth or f"`cdmp {' '.join(argv)}`" not in README.read_text():
        _parse(monkeypatch, capsys, argv)  # else only named in the prose: --help must work
    # the help of the command (and of its sub-command, when the line names one)
    text = _help(capsys, argv[:depth])
    if len(argv) > depth and not argv[depth].startswith("-"):
        with pytest.raises(SystemExit) as e:
            cli.main([*argv[:depth + 1], "--help"])
        if e.value.code == 0:
            text += capsys.readouterr().out
        capsys.readouterr()
    if cli.COMMANDS.get(argv[0], ("",))[0] == cli.CLIENT:
        text += client._parser().format_help()  # --ns, --json: the client's own options
    for path in [t for t in argv if t.endswith(".toml")]:  # the files it names are there
        assert (README.parent / path).is_file(), f"`cdmp {' '.join(argv)}`: no file {path}"
    for flag in {t.split("=", 1)[0] for t in argv if t.startswith("--") and t != "--"}:
        assert re.search(rf"(?<![\w-]){re.escape(flag)}(?![\w-])", text), (
            f"`cdmp {' '.join(argv)}`: {flag} is not in its --help")


def _client_ops() -> set[str]:
    (sub,) = [a for a in client._parser()._actions if isinstance(a, argparse._SubParsersAction)]
    return set(sub.choices)


def test_every_operator_command_of_the_client_is_a_cdmp_command_and_back():
    ops = _client_ops()
    table = {name for name, (module, _) in cli.COMMANDS.items() if module == cli.CLIENT}
    assert ops == table, (f"only the client: {sorted(ops - table)}; only cdmp's table: "
                          f"{sorted(table - ops)}")
    assert {"goal", "pause", "resume", "skip", "abort", "ack"} <= table


def test_every_command_module_exists_so_none_is_hidden():
    for name, (module, _) in {**cli.COMMANDS, **cli.BENCHES}.items():
        assert importlib.util.find_spec(module) is not None, (name, module)


@pytest.mark.parametrize("op", sorted(_client_ops()))
def test_operator_commands_take_the_session_options_after_their_name(op, monkeypatch, capsys):
    """``cdmp status --ns r2 --json``, as the README's configuration section promises."""
    positional = {"mode": ["IDLE"], "teach": ["stop"], "learn": ["d"], "run": ["t"],
                  "goal": ["1,2,3"]}.get(op, [])
    ns = _parse(monkeypatch, capsys, [op, *positional, "--ns", "r2", "--json",
                                      "--zenoh-config=z.json5"])
    assert (ns.op, ns.ns, ns.json, ns.zenoh_config) == (op, "r2", True, "z.json5")


def test_a_negative_goal_is_given_after_a_double_dash(monkeypatch, capsys):
    ns = _parse(monkeypatch, capsys, ["goal", "--json", "--", "-0.1,0.2,0.3"])
    assert ns.goal == "-0.1,0.2,0.3" and ns.json


def test_a_missing_optional_dependency_names_the_extra_to_install(monkeypatch, capsys):
    def needs_matplotlib(argv):
        raise ModuleNotFoundError("No module named 'matplotlib'", name="matplotlib")

    monkeypatch.setattr("cdmp.apps.plot.main", needs_matplotlib)
    assert cli.main(["plot", "run.mcap"]) == 1
    err = capsys.readouterr().err
    assert "matplotlib" in err and "compliant-dmp[tools]" in err, err
