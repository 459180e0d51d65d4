"""What a newcomer reads first says what trips newcomers: the OpenCV BGR order in the
quick start and in `predict`'s docstring, and the package ships its type hints (PEP 561)."""
from __future__ import annotations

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

    section = README.split("\n### ROS 2: `stereo_msgs/DisparityImage`\n", 1)[1].split("\n## ", 1)[0]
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
