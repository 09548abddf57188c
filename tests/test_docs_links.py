"""The README and docs say only what is there: every relative link and anchor resolves, every
``wsnmocap`` subcommand and option they show exists in the command line, every repository path
they name exists and every option they give a benchmark script is one it declares.

Anchors are GitHub's: the heading's text, lower-cased, punctuation removed, spaces made hyphens,
``-1``, ``-2`` ... appended to repeats. Links and commands inside fenced code blocks and code spans
are read as code, never as links.
"""

from __future__ import annotations

import re
import shlex
import unicodedata
from pathlib import Path
from urllib.parse import unquote

import click
import pytest

from test_architecture import LAYERS
from wsnmocap.cli import main as cli_main

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

FENCE = re.compile(r"^ {0,3}(```|~~~)")
CODE_SPAN = re.compile(r"(`+)(.+?)\1", re.S)
LINK = re.compile(r"!?\[(?:[^\[\]]|\[[^\]]*\])*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
HEADING = re.compile(r"^ {0,3}(#{1,6})\s+(.*?)\s*#*\s*$")


def split_code(text: str) -> tuple[str, list[str]]:
    """The page's prose with fenced blocks blanked, and the text of each fenced block."""
    prose, blocks, block, fence = [], [], [], None
    for line in text.split("\n"):
        m = FENCE.match(line)
        if fence is None and m:
            fence, block = m.group(1), []
            prose.append("")
        elif fence is not None and line.strip().startswith(fence):
            blocks.append("\n".join(block))
            fence = None
            prose.append("")
        elif fence is not None:
            block.append(line)
            prose.append("")
        else:
            prose.append(line)
    return "\n".join(prose), blocks


def slug(heading: str) -> str:
    """GitHub's anchor of a heading (github-slugger on the rendered text)."""
    text = CODE_SPAN.sub(lambda m: m.group(2), heading)
    text = re.sub(r"!?\[([^\]]*)\]\([^)]*\)", r"\1", text)  # a link keeps its text
    text = re.sub(r"<[^>]+>", "", text)
    kept = [c for c in text.lower() if c in " -_" or unicodedata.category(c)[0] in "LNM"]
    return "".join(kept).replace(" ", "-")


def anchors(text: str) -> set[str]:
    prose, _ = split_code(text)
    seen: dict[str, int] = {}
    found = set()
    for line in prose.split("\n"):
        m = HEADING.match(line)
        if not m:
            continue
        base = slug(m.group(2))
        n = seen.get(base, 0)
        seen[base] = n + 1
        found.add(base if n == 0 else f"{base}-{n}")
    return found


def relative_links(text: str) -> list[str]:
    prose, _ = split_code(text)
    prose = CODE_SPAN.sub(lambda m: "x" * len(m.group(2)), prose)  # code spans hold no links
    return [t for t in LINK.findall(prose) if not re.match(r"^[a-z][a-z0-9+.-]*:", t, re.I)]


def broken_links(page: Path) -> list[str]:
    """Each relative link of ``page`` whose file or anchor does not exist, with the reason."""
    problems = []
    for target in relative_links(page.read_text()):
        path_part, _, anchor = target.partition("#")
        dest = (page.parent / unquote(path_part)).resolve() if path_part else page
        if not dest.exists():
            problems.append(f"{target}: no file {dest}")
        elif anchor and dest.suffix == ".md" and unquote(anchor) not in anchors(dest.read_text()):
            problems.append(f"{target}: no heading #{unquote(anchor)} in {dest.name}")
    return problems


def command_texts(text: str) -> list[str]:
    """Every fenced block (backslash continuations joined) and every code span of a page."""
    prose, blocks = split_code(text)
    spans = [m.group(2).replace("\n", " ") for m in CODE_SPAN.finditer(prose)]
    return [b.replace("\\\n", " ") for b in blocks] + spans


def shell_commands(code: str) -> list[list[str]]:
    """Shell-like words of ``code``, cut at newlines, ``;``, ``|`` and ``&&``, comments dropped."""
    commands = []
    for line in code.split("\n"):
        lexer = shlex.shlex(line, posix=True, punctuation_chars=True)
        lexer.whitespace_split = True
        try:
            words = list(lexer)
        except ValueError:  # an unbalanced quote in prose-like code: read it word by word
            words = line.split()
        current: list[str] = []
        for w in words:
            if w in (";", "|", "&&", "||", "&"):
                commands.append(current)
                current = []
            else:
                current.append(w)
        commands.append(current)
    return [c for c in commands if c]


def check_invocation(words: list[str]) -> list[str]:
    """Problems with a ``[wsnmocap] SUB [SUB2] --opt ...`` word list: unknown subcommands or options."""
    cmd: click.Command = cli_main
    path = ["wsnmocap"]
    rest = list(words)
    while isinstance(cmd, click.Group) and rest and not rest[0].startswith("-"):
        sub = cmd.commands.get(rest[0])
        if sub is None:
            return [f"`{' '.join(path)} {rest[0]}`: no such subcommand"]
        path.append(rest.pop(0))
        cmd = sub
    if cmd is cli_main:  # the program's name alone, or with its own options
        return []
    names = {"--help", "-h"}
    for p in cmd.params:
        names.update(getattr(p, "opts", []))
        names.update(getattr(p, "secondary_opts", []))
    problems = []
    for w in rest:
        w = w.strip("[]")
        if re.fullmatch(r"--?[A-Za-z][\w-]*(=.*)?", w) and w.split("=")[0] not in names:
            problems.append(f"`{' '.join(path)}`: no option {w.split('=')[0]}")
    return problems


def cli_problems(text: str) -> list[str]:
    """Every ``wsnmocap ...`` command of a page, and every code span that starts with a subcommand
    and an option (``serve --view``), checked against the click command line."""
    problems = []
    for code in command_texts(text):
        for words in shell_commands(code):
            # Subcommands are lower-case words: `wsnmocap Madgwick` names a benchmark row, not a command.
            starts = [i for i, w in enumerate(words) if (w == "wsnmocap" or w.endswith("/wsnmocap"))
                      and (i + 1 == len(words) or re.match(r"[a-z-]", words[i + 1]))]
            for i in starts:
                problems += check_invocation(words[i + 1 :])
            if not starts and len(words) >= 2 and words[0] in cli_main.commands and words[1].startswith("--"):
                problems += check_invocation(words)
    return problems


REPO_PATH = re.compile(r"(?<![\w/.-])((?:benchmarks|tests|examples|docs)/[\w./-]*\w)")
PLACEHOLDER = re.compile(r"[A-Z]{2,}_")  # `examples/NN_name.py` names a pattern, not a file


def missing_paths(text: str) -> list[str]:
    """Repository paths (benchmarks/, tests/, examples/, docs/) named in a page's code that do not exist."""
    found = {m.group(1) for code in command_texts(text) for m in REPO_PATH.finditer(code)}
    return sorted(p for p in found if not PLACEHOLDER.search(p) and not (ROOT / p).exists())


def benchmark_option_problems(text: str) -> list[str]:
    """Options given to a `benchmarks/NAME.py` script in a page's commands that the script never declares."""
    problems = []
    for code in command_texts(text):
        for words in shell_commands(code):
            for i, w in enumerate(words):
                script = ROOT / w.removeprefix("./")
                if not (re.fullmatch(r"benchmarks/\w+\.py", w.removeprefix("./")) and script.exists()):
                    continue
                source = script.read_text()
                for opt in words[i + 1 :]:
                    opt = opt.strip("[]").split("=")[0]
                    if re.fullmatch(r"--[A-Za-z][\w-]*", opt) and f'"{opt}"' not in source and f"'{opt}'" not in source:
                        problems.append(f"{w}: no option {opt}")
    return problems


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_repository_path_shown_exists(page):
    assert missing_paths(page.read_text()) == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_benchmark_option_shown_exists(page):
    assert benchmark_option_problems(page.read_text()) == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_relative_link_and_anchor_resolves(page):
    assert broken_links(page) == []


@pytest.mark.parametrize("page", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_every_command_shown_exists(page):
    assert cli_problems(page.read_text()) == []


def test_readme_shows_the_two_commands_and_the_subcommands():
    readme = (ROOT / "README.md").read_text()
    assert "make demo" in readme and "make test" in readme
    shown = {w[i + 1] for code in command_texts(readme) for w in shell_commands(code)
             for i, x in enumerate(w[:-1]) if x == "wsnmocap"}
    assert {"demo", "eval", "sweep", "serve", "emulate", "view", "data"} <= shown


def test_readme_module_table_names_every_module():
    """README's "What is inside" names every top-level module tests/test_architecture.py gives a layer."""
    readme = (ROOT / "README.md").read_text()
    inside = readme[readme.index("## What is inside") :]
    inside = inside[: inside.index("\n## ", 1)]
    named = set(re.findall(r"`wsnmocap\.(\w+)`", inside))
    assert sorted(set(LAYERS) - {"__init__"} - named) == []


def architecture_table(text: str) -> dict[str, float]:
    """Module -> layer, read from docs/architecture.md's layer table (`| −1 | `arrays`, ... |`)."""
    table = {}
    for line in text.split("\n"):
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) >= 2 and re.fullmatch(r"[−-]?\d+(\.\d+)?", cells[0]):
            for module in re.findall(r"`([\w.]+)`", cells[1]):
                table[module] = float(cells[0].replace("−", "-"))
    return table


def test_architecture_doc_names_every_layer_of_the_test():
    """docs/architecture.md's table is tests/test_architecture.py's LAYERS: same modules, same layers."""
    assert architecture_table((ROOT / "docs" / "architecture.md").read_text()) == {k: float(v) for k, v in LAYERS.items()}


# The checker itself: it must catch what it is for.


def test_slug_matches_github():
    assert slug("Wire format v2: the node's own orientation (`--packet-format v2`, issue 11)") == (
        "wire-format-v2-the-nodes-own-orientation---packet-format-v2-issue-11"
    )
    assert slug("`interp+window`'s speed: the solve schedule") == "interpwindows-speed-the-solve-schedule"
    assert slug("Receiver at 2,000 nodes (issue 15), session by session") == (
        "receiver-at-2000-nodes-issue-15-session-by-session"
    )
    assert slug("Results (Madgwick, default β = 0.1; 11 trials)") == "results-madgwick-default-β--01-11-trials"
    assert anchors("# A\n## A\n```\n# not a heading\n```\n### A\n") == {"a", "a-1", "a-2"}


def test_checker_finds_a_broken_file_and_anchor(tmp_path):
    (tmp_path / "other.md").write_text("# Other page\n\n## Its section\n")
    page = tmp_path / "page.md"
    page.write_text(
        "# Page\n\n[ok](other.md#its-section) [self](#page) [web](https://example.org/x#y)\n"
        "`[in code](missing.md)`\n```\n[in a block](missing.md)\n```\n"
        "[gone](missing.md) [bad anchor](other.md#no-such) [bad self](#nope) ![img](fig.png)\n"
    )
    assert broken_links(page) == [
        f"missing.md: no file {tmp_path / 'missing.md'}",
        "other.md#no-such: no heading #no-such in other.md",
        f"#nope: no heading #nope in page.md",
        f"fig.png: no file {tmp_path / 'fig.png'}",
    ]


def test_checker_finds_missing_paths_and_benchmark_options():
    text = (
        "Run `benchmarks/soak.py` and `benchmarks/no_such.py`, see `tests/test_docs_links.py`, "
        "`examples/NN_name.py`.\n```sh\n.venv/bin/python benchmarks/soak.py --seconds 30 --no-such-flag 1\n```\n"
    )
    assert missing_paths(text) == ["benchmarks/no_such.py"]
    assert benchmark_option_problems(text) == ["benchmarks/soak.py: no option --no-such-flag"]


def test_architecture_table_reader():
    text = "| layer | modules | what |\n|---:|---|---|\n| −1 | `a`, `b` | x `not_a_module` |\n| 4.5 | `c` | y |\n"
    assert architecture_table(text) == {"a": -1.0, "b": -1.0, "c": 4.5}


def test_checker_finds_unknown_subcommands_and_options():
    text = (
        "```sh\nwsnmocap eval --trials all --seeds 5 \\\n   --no-such-option 3   # a comment --ignored\n"
        "wsnmocap frobnicate --x\n.venv/bin/wsnmocap data fetch broad --dest d; wsnmocap data nope\n```\n"
        "Inline: `serve --view 8780`, `serve --nope`, `wsnmocap.hybrid`, `wsnmocap Madgwick` and `wsnmocap demo --quick`.\n"
    )
    assert cli_problems(text) == [
        "`wsnmocap eval`: no option --no-such-option",
        "`wsnmocap frobnicate`: no such subcommand",
        "`wsnmocap data nope`: no such subcommand",
        "`wsnmocap serve`: no option --nope",
    ]
