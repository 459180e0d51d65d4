"""What a newcomer reads first says what trips newcomers: the OpenCV BGR order in the
quick start and in `predict`'s docstring, and the package ships its type hints (PEP 561)."""
from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from litematch_sdk.runtime.matcher import StereoMatcher

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()


def _section(title: str) -> str:
    return README.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def test_quick_start_and_predict_docstring_say_opencv_arrays_need_bgr() -> None:
    quick = _section("Quick start")
    code = quick.split("```python\n", 1)[1].split("```", 1)[0]
    assert re.search(r"predict\(cv2\.imread\(.*bgr=True\)", code)                   # shown in code, not only prose
    assert "**OpenCV arrays are BGR: pass `bgr=True`.**" in quick
    first_lines = "\n".join((StereoMatcher.predict.__doc__ or "").splitlines()[:2])
    assert "bgr=True" in first_lines and "RGB" in first_lines


def test_the_package_ships_py_typed() -> None:
    tomllib = pytest.importorskip("tomllib")
    assert (REPO / "litematch_sdk" / "py.typed").is_file()
    data = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]
    assert "py.typed" in data["litematch_sdk"]


def test_the_ros_node_snippet_is_python_and_uses_the_module() -> None:
    import ast

    cameras = (REPO / "docs" / "cameras.md").read_text()
    section = cameras.split("\n## ROS 2: `stereo_msgs/DisparityImage`\n", 1)[1].split("\n## ", 1)[0]
    code = section.split("```python\n", 1)[1].split("```", 1)[0]
    ast.parse(code)
    assert "from litematch_sdk.geometry.ros import disparity_image, fill_message" in code
    import litematch_sdk.geometry.ros as ros

    assert callable(ros.disparity_image) and callable(ros.fill_message)


def test_the_first_code_block_keeps_two_commands_each_with_its_time_and_size() -> None:
    block = README.split("```sh\n", 1)[1].split("```", 1)[0]
    lines = [line for line in block.splitlines() if line.strip()]
    assert len(lines) == 2                                          # .ci/run runs the second one
    assert '.[openvino]' in lines[0] and '.[test]' in lines[1] and "pytest" in lines[1]
    for line in lines:
        assert re.search(r"#\s*~[\d.]+ min.*, [\d.]+ [MG]B$", line), line


# --------------------------------------------------------------------------- the README a user reads
DOCS = [REPO / "README.md", REPO / "CHANGELOG.md", REPO / "export" / "README.md",
        REPO / "weights_manifest" / "README.md", *sorted((REPO / "docs").glob("*.md")),
        *sorted((REPO / "docs").glob("*/*.md"))]


def _renderer():
    """scripts/render_results.py, imported by path (scripts/ is not a package)."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("render_results", REPO / "scripts" / "render_results.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module                 # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_the_readme_is_short_and_tells_no_history() -> None:
    assert len(README.splitlines()) <= 300
    for word in ("session", "superseded"):
        assert word not in README.lower(), word


def test_no_doc_names_an_issue_number() -> None:
    for path in DOCS:
        assert not re.search(r"\bissues? \d", path.read_text(), re.I), path


def test_every_table_in_the_docs_is_the_one_its_data_renders() -> None:
    render = _renderer().render
    rendered = [p for p in DOCS if "<!-- render:" in p.read_text()]
    assert REPO / "README.md" in rendered and len(rendered) >= 6
    for path in rendered:
        text = path.read_text()
        assert render(text, str(path)) == text, f"{path}: stale table; run python scripts/render_results.py"


def test_a_figure_typed_over_a_rendered_table_is_put_back() -> None:
    render = _renderer().render
    quoted = re.search(r"<!-- render: headline -->.*?\| \*\*([\d.]+)\*\* \|", README, re.S).group(1)
    typed = README.replace(f"| **{quoted}** |", "| **0.01** |", 1)
    assert typed != README and render(typed) == README


def test_the_backend_table_lists_the_registry() -> None:
    from litematch_sdk.backends import registry

    block = README.split("<!-- render: backends -->", 1)[1].split("<!-- /render -->", 1)[0]
    rows = [line for line in block.splitlines()[3:] if line.startswith("| `")]        # past the header
    assert len(rows) == len(registry.BACKENDS)
    for s in registry.BACKENDS:
        row = next(r for r in rows if r.startswith(f"| `{s.name}` |"))
        assert f"| {', '.join(s.devices)} | {', '.join(s.precisions)} |" in row


def test_the_quoted_evaluation_is_the_shipped_entries_metrics() -> None:
    results = json.loads((REPO / "docs" / "results" / "xeon-amx-2026-12-18.json").read_text())["runs"]
    for run_id, metric_set in (("eval-synthetic", "synthetic-16x256x512"), ("eval-middlebury", "middlebury-1")):
        rows = {r["method"]: r for r in results[run_id]["rows"]}
        for name in ("litematch-base-synth-v5", "litematch-ir-synth-v5"):
            metrics = json.loads((REPO / "weights_manifest" / f"{name}.json").read_text())["metrics"][metric_set]
            for key in ("epe", "d1", "bad1", "bad2"):
                assert rows[name][key] == pytest.approx(metrics[key], abs=1e-4), (run_id, name, key)
                assert rows["sgbm"][key] == pytest.approx(metrics[f"sgbm_{key}"], abs=1e-4), (run_id, key)


def test_every_shipped_starter_has_a_model_card() -> None:
    for path in sorted((REPO / "weights_manifest").glob("litematch-*.json")):
        entry = json.loads(path.read_text())
        card = REPO / entry["card"]
        assert card == REPO / "docs" / "models" / f"{entry['name']}.md" and card.is_file(), entry["name"]
        text = card.read_text()
        for section in ("Intended use", "Training data", "Training procedure", "Evaluation", "Limitations",
                        "Licence"):
            assert f"\n## {section}\n" in text, (card, section)
        assert f"<!-- render: recipe-{entry['name']} -->" in text       # its recipe comes from the manifest
        assert "litematch eval --dataset" in text and entry["license"].lower() in text.lower()


# --------------------------------------------------------------------------- names the README uses exist
def _code(text: str) -> list[str]:
    """Every fenced block's lines and every inline code span."""
    blocks = re.findall(r"```[a-z]*\n(.*?)```", text, re.S)
    inline = re.findall(r"`([^`\n]+)`", re.sub(r"```.*?```", "", text, flags=re.S))
    return [line for b in blocks for line in b.replace("\\\n", " ").splitlines()] + inline


def _cli_calls(text: str) -> list[list[str]]:
    calls = []
    for line in _code(text):
        for part in re.split(r"&&|\|", line.split("  #")[0]):
            words = re.sub(r"[\[\]]", " ", part).split()
            if "litematch" in words:
                calls.append(words[words.index("litematch") + 1:])
    return calls


def _check_cli(words: list[str]) -> list[str]:
    import click

    from litematch_sdk.cli import main

    command, ctx, path = main, click.Context(main), ["litematch"]
    while isinstance(command, click.Group) and words and not words[0].startswith("-"):
        sub = command.get_command(ctx, words[0])
        if sub is None:
            return [f"`{' '.join(path)}` has no subcommand {words[0]!r}"]
        command, path, words = sub, [*path, words[0]], words[1:]
    options = {o for p in command.params for o in (*p.opts, *p.secondary_opts)} | {"--help", "-h"}
    return [f"`{' '.join(path)}` has no option {w.split('=')[0]}" for w in words
            if w.startswith("-") and w.split("=")[0] not in options and not re.match(r"-\d", w)]


def test_every_litematch_command_the_docs_show_exists() -> None:
    errors, seen = [], 0
    for path in DOCS:
        for words in _cli_calls(path.read_text()):
            seen += 1
            errors += [f"{path.name}: {e}" for e in _check_cli(words)]
    assert seen > 100 and not errors, "\n".join(errors)


def test_the_checker_catches_a_missing_option_and_subcommand() -> None:
    assert _check_cli(["infer", "a.png", "b.png", "--colorbar"]) == []
    assert _check_cli(["infer", "--colourbar"]) == ["`litematch infer` has no option --colourbar"]
    assert _check_cli(["weights", "lst"]) == ["`litematch weights` has no subcommand 'lst'"]


def _resolves(dotted: str) -> bool:
    import importlib

    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        for name in parts[i:]:
            if not hasattr(obj, name):
                return False
            obj = getattr(obj, name)
        return True
    return False


def test_every_module_and_function_the_readme_names_exists() -> None:
    from dataclasses import fields

    from litematch_sdk.runtime.result import StereoResult

    dotted = set(re.findall(r"\blitematch_sdk(?:\.\w+)+", README))
    assert len(dotted) >= 4
    assert [d for d in dotted if not _resolves(d)] == []
    attrs = {f.name for f in fields(StereoResult)} | set(dir(StereoResult))
    assert not {a for a in re.findall(r"\bresult\.(\w+)", README) if a not in attrs}
    assert not {a for a in re.findall(r"\bmatcher\.(\w+)", README) if not hasattr(StereoMatcher, a)}
    files = set(re.findall(r"\b((?:examples|benchmarks|scripts|experiments|docs|export|weights_manifest)/[\w./-]+)",
                           README))
    assert len(files) >= 10
    outputs = {f for f in files if f.endswith(".onnx")}                         # what `litematch export` writes
    assert [f for f in files - outputs if not (REPO / f.rstrip(".")).exists()] == []
    assert not _resolves("litematch_sdk.runtime.matcher.no_such_function")


def test_every_script_says_what_it_measures_and_its_command() -> None:
    """benchmarks/ (timing), experiments/ (probes), scripts/ (docs tools): each runnable script opens
    with what it does and the command that runs it, and none puts a folder on sys.path."""
    scripts = [p for folder in ("benchmarks", "experiments", "scripts") for p in sorted((REPO / folder).iterdir())
               if p.suffix == ".sh" or (p.suffix == ".py" and '__name__ == "__main__"' in p.read_text())]
    assert len(scripts) >= 20
    for path in scripts:
        rel = path.relative_to(REPO).as_posix()
        head = "\n".join(path.read_text().splitlines()[:40])
        assert rel in head, f"{rel}: its docstring should show the command that runs it"
        assert "sys.path.insert" not in path.read_text() and "sys.path.append" not in path.read_text(), rel


def _anchors(path: Path) -> set[str]:
    """GitHub's anchors of a Markdown file's headings."""
    return {re.sub(r"[^\w\- ]", "", m.group(1).strip().lower()).replace(" ", "-")
            for m in re.finditer(r"^#+ (.*)$", path.read_text(), re.M)}


def test_every_relative_link_in_the_docs_reaches_its_file_and_heading() -> None:
    broken = []
    for path in DOCS:
        for link in re.findall(r"\]\(([^)\s]+)\)", path.read_text()):
            if re.match(r"[a-z]+:", link):
                continue
            target, _, anchor = link.partition("#")
            dest = (path.parent / target).resolve() if target else path
            if not dest.exists() or (anchor and dest.suffix == ".md" and anchor not in _anchors(dest)):
                broken.append(f"{path.relative_to(REPO)}: {link}")
    assert broken == []


def test_every_keyword_the_readme_passes_is_a_parameter() -> None:
    import inspect

    from litematch_sdk.runtime.result import StereoResult

    functions = {"predict": StereoMatcher.predict, "predict_batch": StereoMatcher.predict_batch,
                 "StereoMatcher": StereoMatcher.__init__, "to_depth": StereoResult.to_depth,
                 "to_points": StereoResult.to_points}
    calls = re.findall(r"\b(" + "|".join(functions) + r")\(([^()]*(?:\([^()]*\)[^()]*)*)\)", README)
    assert len(calls) >= 6
    unknown = {(name, kw) for name, args in calls for kw in re.findall(r"\b(\w+)=", args)
               if kw not in inspect.signature(functions[name]).parameters}
    assert unknown == set()


def test_every_module_and_file_of_the_package_the_docs_name_exists() -> None:
    """Modules move and get renamed: every ``litematch_sdk.x.y`` and ``litematch_sdk/x/y.py`` in any
    doc must still be there."""
    missing = []
    for path in DOCS:
        text = path.read_text()
        missing += [f"{path.name}: {d}" for d in sorted(set(re.findall(r"\blitematch_sdk(?:\.\w+)+", text)))
                    if not _resolves(d)]
        missing += [f"{path.name}: {f}" for f in sorted(set(re.findall(r"\blitematch_sdk/[\w/]+\.py", text)))
                    if not (REPO / f).exists()]
    assert missing == []
