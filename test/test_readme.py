"""The documentation's commands, as a newcomer types them after `make test` or `make demo` in a fresh clone.

The documents are README.md, every page of docs/ and the shipped model's STATUS.md (documents()).
Every line of every ```bash block in them is either run here or listed in NOT_RUN with the reason;
a line that is neither fails the test by name, so a documented line can never drift from the code
unnoticed. The labcl_* lines run as typed, through `.venv/bin` on PATH (where the set-up installs
the package's commands), in a temporary folder that holds what the documents' paths expect of a
clone (`config/`, the shipped model, the shipped model's training checkpoint) and the inputs a
reader brings (a folder of images and two bags), one after the other in the documents' order
(a line that appears again later runs once), at small sizes (SIZES, PLACEHOLDERS, PATHS,
CONFIG_SIZES below). Every labcl_* command (and `python -m labcl_ros...` command) of the documents,
in the bash blocks and in inline code, is also checked against its command's own argparse parser,
flag by flag.
"""

from __future__ import annotations

import contextlib
import importlib
import importlib.metadata
import importlib.util
import io
import json
import os
import re
import shlex
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]
README = REPO_ROOT / "README.md"
DOCS = REPO_ROOT / "docs"
# The docs/ pages whose lines use what an earlier page made (runs/cpu of the training page, for
# one), in the order they run after README.md; any other page of docs/ runs after them, by name.
DOCS_ORDER = ("training.md", "evaluation.md", "synthetic.md", "model.md", "figures.md", "speed.md", "node.md")
# The shipped model's training run: its "how to continue" lines start from its checkpoint.
SHIPPED_RUN = Path("checkpoints") / "labcl_light_mixed"
VENV_BIN = REPO_ROOT / ".venv" / "bin"
RUN_TIMEOUT_S = 300

# Lines of the bash blocks that this test does not run, by pattern, with the reason. Every other
# line must be a labcl_* command, and runs.
NOT_RUN: list[tuple[str, str]] = [
    (r"^make (demo|test)$", "the set-up itself: this test runs inside `make test`, and test/tools/test_demo.py "
                            "runs the demo"),
    (r"^(cd ~/ros2_ws|git clone |colcon build |source install/setup\.bash$)",
     "a colcon workspace in the home folder; test/test_package_build.py builds the package with colcon in a "
     "temporary workspace"),
    (r"^python3 -m pip install -r ", "installs into the Python that ROS uses, from the network"),
    (r"^ros2 ", "needs the ros2 command line, which is not on PyPI; test/test_package_build.py starts the "
                "installed executables the way `ros2 run` resolves them"),
    (r"^export FAST(RTPS|DDS)_DEFAULT_PROFILES_FILE=", "needs `ros2 pkg prefix`; the profile itself is used by "
                                                       "the demo and the node tests"),
    (r"^export ROS_DOMAIN_ID=", "the environment of the stress runs that follow it, which are not run here"),
    (r"^\.venv/bin/pytest ", "the tests themselves, which `make test` runs"),
    (r"^python -m labcl_ros\.tools\.(stress|latency)( |$)", "the long forms of the stress and latency runs (a "
                                                            "minute and more each); test/hardening and "
                                                            "test/tools/test_latency_tool.py run them shortened "
                                                            "(their arguments are parsed here)"),
    (r"^torchrun ", "four DDP processes; test/training/test_distributed.py runs the DDP path (its labcl_train "
                    "arguments are parsed here)"),
    (r"^labcl_train .*--config config/train_ps2\.yaml", "the paper's recipe: ResNet-50 at 512 px with 2048-wide "
                                                       "projectors and 8 loader workers, minutes and gigabytes "
                                                       "even for one step here (its arguments are parsed here)"),
]

# Sizes cut to a few images and a step or two: flag -> value, wherever the flag appears.
SIZES = {
    "--count": "6",  # images to generate or to show
    "--test-fraction": "0.5",  # so that 6 images of seed 1 have a test split (2 images)
    "--epochs": "1",
    "--max-images": "4",
    "--threads": "1",
    "--frames": "6",  # a synthetic drive's images
    "--max-per-drive": "4",
    "--max-pairs": "4",
}
# Placeholders of synopsis lines: whole tokens, or <name> anywhere in a token. <row>: an ablation
# row trained once (baseline and full LaB-CL train once per seed, in <row>_seed<S>/).
PLACEHOLDERS = {"DIR": "synth_dir", "N": "6", "S": "1", "F": "0.5", "K": "1", "T": "0.5", "<row>": "cl"}
# Paths that are not in a clone: a prefix of a token -> what stands in for it here.
PATHS = {
    "/data/ps2.0": "data/synth",  # PS2.0 itself: the synthetic data in its layout, made by the Training block
    "my_detector_predictions/": "eval/predictions/",  # another detector's predictions: labcl_eval's own
    "data_synth/train": "data/synth",  # the shipped model's data sets (The shipped model section)
    "data_synth/test": "data/synth",
    "data_synth": "data/synth",
    # One real frame as a timing view (labcl_bench --image): the demo's annotated frame stands in.
    "../shared/real_samples/20160725-5-652.jpg": str(REPO_ROOT / "docs" / "demo_frame.png"),
    "../shared/real_samples": "data/synth",
    "/tmp/synth_2000": "synth_2000",
    "../shared/psdet": "psdet",  # the PSDet copy beside a clone: a few written strips in its layout
    "my_car_data": "data/synth",  # a user's own labelled images, for fine-tuning
}
# Training configs are copied into the folder with these values.
CONFIG_SIZES = {"epochs": 1, "batch_size": 2, "steps_per_epoch": 2, "max_images": 4, "max_val_images": 2,
                "workers": 0}
# Flags added to commands whose defaults take long.
EXTRA_FLAGS = {"labcl_bench": ["--runs", "2", "--warmup", "0", "--batch-sizes", "1"]}


@dataclass
class DocLine:
    where: str  # the document and the 1-based line where the command starts: "docs/training.md:12"
    text: str  # the command as written, continuation lines joined, without its comment
    argv: list[str]


def documents() -> list[Path]:
    """README.md, the pages of docs/ (DOCS_ORDER first, then the others by name) and the shipped
    model's STATUS.md: every document whose command lines this test checks, in their run order."""
    pages = sorted(DOCS.glob("*.md"), key=lambda page: (DOCS_ORDER.index(page.name) if page.name in DOCS_ORDER
                                                        else len(DOCS_ORDER), page.name))
    return [README, *pages, REPO_ROOT / SHIPPED_RUN / "STATUS.md"]


def _name(path: Path) -> str:
    return str(path.relative_to(REPO_ROOT))


def all_bash_lines() -> list[DocLine]:
    return [line for path in documents() for line in bash_lines(path.read_text(), _name(path))]


def all_inline_commands() -> list[DocLine]:
    return [line for path in documents() for line in inline_commands(path.read_text(), _name(path))]


def console_scripts() -> dict[str, str]:
    """The package's commands and their modules, from setup.py."""
    text = (REPO_ROOT / "setup.py").read_text()
    return dict(re.findall(r'"(labcl_\w+) = ([\w.]+):main"', text))


def bash_lines(text: str, name: str) -> list[DocLine]:
    """The commands of the ```bash blocks of one document: continuation lines joined, comments
    dropped, one entry per command of `a && b`."""
    lines = text.splitlines()
    found: list[DocLine] = []
    in_block, pending, start = False, "", 0
    for number, line in enumerate(lines, 1):
        if line.startswith("```"):
            in_block = line.strip() == "```bash"
            continue
        if not in_block:
            continue
        if not pending:
            start = number
        pending += line.rstrip()
        if pending.endswith("\\"):
            pending = pending[:-1] + " "
            continue
        argv = shlex.split(pending, comments=True)
        pending = ""
        for command in _split_and(argv):
            found.append(DocLine(f"{name}:{start}", " ".join(command), command))
    return found


def inline_commands(text: str, name: str) -> list[DocLine]:
    """labcl_* and `python -m labcl_ros...` commands in inline code outside the code blocks."""
    scripts = console_scripts()
    found = []
    in_block = False
    for number, line in enumerate(text.splitlines(), 1):
        if line.startswith("```"):
            in_block = not in_block
            continue
        if in_block:
            continue
        for span in re.findall(r"`([^`]+)`", line):
            try:
                argv = shlex.split(span.replace("\\|", "|"))
            except ValueError:
                continue
            for command in _split_and(argv):
                module = len(command) > 2 and command[:2] == ["python", "-m"] and command[2].startswith("labcl_ros")
                if command[0] in scripts or module:
                    found.append(DocLine(f"{name}:{number}", " ".join(command), command))
    return found


def _split_and(argv: list[str]) -> list[list[str]]:
    commands, current = [], []
    for token in argv:
        if token in ("&&", ";", "||"):
            commands.append(current)
            current = []
        else:
            current.append(token)
    return [c for c in commands + [current] if c]


def not_run_reason(line: DocLine) -> str | None:
    for pattern, reason in NOT_RUN:
        if re.search(pattern, line.text):
            return reason
    return None


def without_brackets(argv: list[str], keep: bool) -> list[str]:
    """A synopsis line's optional parts `[--flag VALUE]`: all of them (keep) or none."""
    out, depth = [], 0
    for token in argv:
        opens, closes = token.startswith("["), token.endswith("]")
        bare = token.lstrip("[").rstrip("]")
        depth += opens
        if depth == 0 or keep:
            out.append(bare)
        depth -= closes
    return out


def substitute(argv: list[str]) -> list[str]:
    """A documented argv with SIZES, PLACEHOLDERS and PATHS applied."""
    out = []
    for index, token in enumerate(argv):
        if index > 0 and argv[index - 1] in SIZES:
            token = SIZES[argv[index - 1]]
        elif token in PLACEHOLDERS:
            token = PLACEHOLDERS[token]
        for name, value in PLACEHOLDERS.items():
            if name.startswith("<"):
                token = token.replace(name, value)
        for prefix, value in PATHS.items():
            if token == prefix or token.startswith(prefix.rstrip("/") + "/"):
                token = value.rstrip("/") + token[len(prefix.rstrip("/")):]
                break
        out.append(token)
    return out


def parser_of(command: str, module: str | None = None):
    """The argparse parser of a labcl_* command (or of a module run with `python -m`)."""
    module = module or console_scripts()[command]
    loaded = importlib.import_module(module)
    builder = getattr(loaded, "build_parser", None) or getattr(loaded, "_parser", None)
    return builder() if builder is not None else None


def option_strings(parser) -> set[str]:
    """Every option of the parser and of its subcommands."""
    import argparse

    options = set(parser._option_string_actions)
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                options |= option_strings(sub)
    return options


def parse_error(parser, argv: list[str]) -> str | None:
    """argparse's complaint about argv, or None when it parses."""
    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            parser.parse_args(argv)
    except SystemExit as exc:
        return stderr.getvalue().strip() or f"exit {exc.code}"
    return None


def command_argv(line: DocLine) -> tuple[str, list[str]] | None:
    """(module, arguments) of a labcl_* command inside the line, also behind torchrun -m, or of a
    `python -m labcl_ros...` line."""
    argv = line.argv
    if argv[0] in console_scripts():
        return console_scripts()[argv[0]], argv[1:]
    for launcher in ("torchrun", "python"):
        if argv[0] == launcher and "-m" in argv:
            module = argv[argv.index("-m") + 1]
            if module.startswith("labcl_ros."):
                return module, argv[argv.index("-m") + 2:]
    return None


# ---------------------------------------------------------------------------------------------
# Fast checks: every line is known, every command and flag is accepted.


def test_the_documents_are_read():
    names = [_name(path) for path in documents()]
    assert names[0] == "README.md" and all((REPO_ROOT / name).is_file() for name in names), names
    assert {f"docs/{page}" for page in DOCS_ORDER} <= set(names), "a page of DOCS_ORDER is missing from docs/"


def test_every_bash_line_is_run_or_listed_with_a_reason():
    unknown = [f"{line.where}: {line.text}" for line in all_bash_lines()
               if not_run_reason(line) is None and line.argv[0] not in console_scripts()]
    assert not unknown, ("documented lines that test/test_readme.py neither runs nor lists in NOT_RUN (add a "
                         "pattern with the reason, or make it a labcl_* command):\n" + "\n".join(unknown))


def test_quick_start_has_exactly_the_two_set_up_commands():
    text = README.read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    block = section.split("```bash\n", 1)[1].split("```", 1)[0]
    commands = [" ".join(shlex.split(line, comments=True)) for line in block.splitlines()]
    assert [c for c in commands if c] == ["make demo", "make test"]
    assert ".venv/bin" in section, "the Quick start says how to reach the commands (.venv/bin)"


def test_every_command_line_of_the_bash_blocks_parses():
    problems = []
    for line in all_bash_lines():
        found = command_argv(line)
        if found is None:
            continue
        module, args = found
        if importlib.util.find_spec(module) is None:
            problems.append(f"{line.where}: {line.text}\n    no module {module}")
            continue
        parser = parser_of("", module)
        for keep in (False, True):  # without and with a synopsis line's optional parts
            error = parse_error(parser, substitute(without_brackets(args, keep)))
            if error:
                problems.append(f"{line.where}: {line.text}\n    {module}: {error}")
    assert not problems, "\n".join(problems)


def test_every_flag_of_inline_commands_is_an_option_of_its_command():
    problems = []
    lines = all_inline_commands()
    assert any(line.argv[0] == "labcl_eval" for line in lines), "inline commands not found: the parser broke"
    for line in lines:
        argv = line.argv
        if argv[0] == "python":
            module = argv[2]
            if importlib.util.find_spec(module) is None:
                problems.append(f"{line.where}: {line.text}\n    no module {module}")
                continue
            parser, flags = parser_of("", module), argv[3:]
        else:
            parser, flags = parser_of(argv[0]), argv[1:]
        flags = [f.lstrip("[").rstrip("]").split("=", 1)[0] for f in flags]
        flags = [f for f in flags if f.startswith("--")]
        if parser is None:
            if flags:
                problems.append(f"{line.where}: {line.text}\n    its module has no build_parser() or "
                                f"_parser() to check {flags} against")
            continue
        unknown = sorted(set(flags) - option_strings(parser))
        if unknown:
            problems.append(f"{line.where}: {line.text}\n    {argv[0]} has no {', '.join(unknown)}")
    assert not problems, "\n".join(problems)


def _needs_the_venv() -> None:
    if not VENV_BIN.is_dir():  # e.g. `colcon test` in a ROS workspace
        pytest.skip(f"no {VENV_BIN}: the README's commands are checked in the set-up of `make test`")


def test_the_set_up_installs_the_commands_editable_from_this_tree():
    """`make .venv` (and so `make test` and `make demo`) installs the package editable into .venv:
    every console script is in .venv/bin and runs this tree's code."""
    _needs_the_venv()
    missing = [name for name in console_scripts() if not os.access(VENV_BIN / name, os.X_OK)]
    assert not missing, f"not in {VENV_BIN}: {', '.join(missing)} (run `make .venv`, which installs them)"
    direct_url = json.loads(importlib.metadata.distribution("labcl_ros").read_text("direct_url.json") or "{}")
    assert direct_url.get("dir_info", {}).get("editable") is True, direct_url
    assert Path(direct_url["url"].removeprefix("file://")).resolve() == REPO_ROOT


def test_the_readme_line_parser():
    readme = "\n".join([
        "```bash", "labcl_eval --data d \\", "    --out e   # a comment", "make demo && make test", "```",
        "```python", "labcl_eval --nope", "```", "Text `labcl_synth --stats DIR` and `labcl_ros/models/x.pt`.",
    ])
    assert [(line.where, line.argv) for line in bash_lines(readme, "R.md")] == [
        ("R.md:2", ["labcl_eval", "--data", "d", "--out", "e"]), ("R.md:4", ["make", "demo"]),
        ("R.md:4", ["make", "test"])]
    assert [line.argv for line in inline_commands(readme, "R.md")] == [["labcl_synth", "--stats", "DIR"]]
    assert without_brackets(["a", "[--b]", "[--c", "1]", "d"], keep=False) == ["a", "d"]
    assert without_brackets(["a", "[--b]", "[--c", "1]", "d"], keep=True) == ["a", "--b", "--c", "1", "d"]
    assert substitute(["labcl_synth", "--out", "DIR", "--count", "2200", "--gt", "/data/ps2.0/testing/all",
                       "--out", "eval_<row>"]) == [
        "labcl_synth", "--out", "synth_dir", "--count", "6", "--gt", "data/synth/testing/all", "--out",
        "eval_cl"]


# ---------------------------------------------------------------------------------------------
# The commands themselves.


def _workspace(root: Path) -> None:
    """What the documents' paths expect of a clone, and the inputs a reader brings."""
    from labcl_ros.bag.make_bag import make_bag
    from labcl_ros.data.synth import generate_dataset

    for path in (REPO_ROOT / "config").glob("*"):
        target = root / "config" / path.name
        target.parent.mkdir(parents=True, exist_ok=True)
        data = yaml.safe_load(path.read_text()) if path.suffix == ".yaml" else None
        if isinstance(data, dict) and "model" in data and "epochs" in data:  # a training config
            data.update(CONFIG_SIZES)
            for source in data.get("data") or []:
                source["path"] = substitute([source["path"]])[0]
            target.write_text(yaml.safe_dump(data, sort_keys=False))
        else:
            shutil.copy2(path, target)
    models = root / "labcl_ros" / "models"
    models.mkdir(parents=True)
    for model in (REPO_ROOT / "labcl_ros" / "models").glob("*.pt"):
        (models / model.name).symlink_to(model)
    (root / SHIPPED_RUN).mkdir(parents=True)  # the file only: a run's output never lands in the repository
    (root / SHIPPED_RUN / "last.pt").symlink_to(REPO_ROOT / SHIPPED_RUN / "last.pt")
    (root / "docs").mkdir()  # written by `labcl_synth --sheet docs/...`, never the repository's own
    _psdet_strips(root / "psdet")
    generate_dataset(root / ".images", 3, seed=0, progress=False)
    shutil.copytree(root / ".images" / "training", root / "my_images")
    make_bag(root / "my_images", root / "drive.mcap", "mcap")
    make_bag(root / "my_images", root / "drive.bag", "ros1")


def _psdet_strips(root: Path) -> None:
    """Two half-size strips per drive, for the default validation drives and one training drive."""
    import cv2
    import numpy as np

    from labcl_ros.data.psdet import DEFAULT_VAL_DRIVES

    for drive in (*DEFAULT_VAL_DRIVES, "Open/parking_key_point0828_L"):
        images, labels = root / drive, root / f"{drive}_xml"
        images.mkdir(parents=True)
        labels.mkdir(parents=True)
        for frame in range(2):
            cv2.imwrite(str(images / f"{frame:06d}.jpg"), np.full((300, 96, 3), 90, np.uint8))
            points = "".join(f"<object><name>01 key_point</name><polygon><pt><x>150</x><y>{y}</y></pt></polygon>"
                             "</object>" for y in (200, 320))
            (labels / f"{frame:06d}.xml").write_text(f"<annotation>{points}</annotation>")


@pytest.mark.slow
def test_documented_command_lines_run(tmp_path):
    """Each labcl_* line of the bash blocks, in the documents' order, exits 0 (a line that appeared
    before, after substitution, runs once)."""
    _needs_the_venv()
    scripts = console_scripts()
    missing = [name for name in scripts if not os.access(VENV_BIN / name, os.X_OK)]
    assert not missing, f"not in {VENV_BIN}: {', '.join(missing)} (run `make .venv`, which installs them)"
    _workspace(tmp_path)
    env = {**os.environ, "PATH": os.pathsep.join([str(VENV_BIN), os.environ.get("PATH", "")]),
           "OMP_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    ran: list[str] = []
    seen: set[tuple[str, ...]] = set()
    for line in all_bash_lines():
        if not_run_reason(line) is not None:
            continue
        argv = substitute(without_brackets(line.argv, keep=False)) + EXTRA_FLAGS.get(line.argv[0], [])
        if tuple(argv) in seen:
            continue
        seen.add(tuple(argv))
        executable = shutil.which(argv[0], path=env["PATH"])
        assert executable == str(VENV_BIN / argv[0]), f"{argv[0]} resolves to {executable}, not .venv/bin"
        try:
            result = subprocess.run(argv, cwd=tmp_path, env=env, capture_output=True, text=True,
                                    timeout=RUN_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            pytest.fail(f"{line.where}: {line.text}\n  ran as: {shlex.join(argv)}\n"
                        f"  did not finish within {RUN_TIMEOUT_S} s")
        if result.returncode != 0:
            pytest.fail(f"{line.where}: {line.text}\n  ran as: {shlex.join(argv)} (in a folder laid "
                        f"out like the repository)\n  exit {result.returncode}\n{result.stdout[-2000:]}\n"
                        f"{result.stderr[-3000:]}")
        ran.append(line.argv[0])
    # The sections a newcomer follows: if these vanish, the parser above is broken, not the README.
    assert {"labcl_replay", "labcl_synth", "labcl_train", "labcl_eval"} <= set(ran), ran
    assert (tmp_path / "runs" / "cpu" / "last.pt").is_file() and (tmp_path / "eval" / "summary.json").is_file()
