"""The documentation under docs/: generated CLI reference, runnable tutorials.

The full build (``mkdocs build --strict``: every page, every docstring of the API
reference, every link) runs in scripts/test.sh after the test suite.
"""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

from tests.conftest import REPO

DOCS = REPO / "docs"
BLOCK = re.compile(r"```python\n(.*?)```", re.DOTALL)


def _hook():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location(
        "cli_reference", DOCS / "hooks" / "cli_reference.py"
    )
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cli_reference_covers_every_command_and_option() -> None:
    from safin.cli import _build_parser

    hook = _hook()
    page = (DOCS / "cli.md").read_text()
    assert hook.MARKER in page
    text = hook.on_page_markdown(page)
    assert hook.MARKER not in text
    parser = _build_parser()
    for name, sub in hook._subparsers(parser):
        assert f"## `safin {name}`" in text
        for action in sub._actions:
            for opt in action.option_strings:
                assert opt in text, (name, opt)
    assert "`safin cosim sumo`" in text  # nested sub-commands too


def test_api_pages_list_every_module() -> None:
    hook = _hook()
    for page in (DOCS / "api").glob("*.md"):
        for pkg in hook.API_MARKER.findall(page.read_text()):
            mods = hook.api_modules(pkg)
            root = REPO / "src" / Path(*pkg.split("."))
            files = {p.stem for p in root.glob("*.py")} - {"__init__", "__main__"}
            assert {m.rsplit(".", 1)[-1] for m in mods[1:]} == files
    listed = {
        m
        for p in (DOCS / "api").glob("*.md")
        for m in hook.API_MARKER.findall(p.read_text())
    }
    pkgs = {p.parent.name for p in (REPO / "src" / "safin").glob("*/__init__.py")}
    assert {f"safin.{p}" for p in pkgs} | {"safin"} == listed


def _renders_rgb_array() -> bool:
    if importlib.util.find_spec("gymnasium") is None:
        return False
    from safin.envs.lane_change import LaneChangeEnv

    return "rgb_array" in LaneChangeEnv.metadata.get("render_modes", [])


def _blocks(page: str) -> list[str]:
    return BLOCK.findall((DOCS / "tutorials" / page).read_text())


@pytest.mark.parametrize(
    "page",
    [
        "shield-your-planner.md",
        "train-with-the-shield.md",
        "replay-real-world-data.md",
    ],
)
def test_tutorial_code_runs(
    page: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    ns: dict[str, object] = {"__name__": "__tutorial__"}
    ran = 0
    for code in _blocks(page):
        needs = re.findall(r"^(?:from|import) (\w+)", code, re.MULTILINE)
        missing = [m for m in needs if importlib.util.find_spec(m) is None]
        if missing:
            continue  # an optional extra this installation lacks
        if "make_vec_env" in code and not _renders_rgb_array():
            continue  # make_vec_env asks for render_mode="rgb_array" (issue 17's env part)
        exec(compile(code, f"{page}:block{ran}", "exec"), ns)  # noqa: S102
        ran += 1
    assert ran >= 1
    if page == "replay-real-world-data.md":
        from safin.cli import main

        assert (
            main(["simulate", "logged.json", "--planner", "safin", "--out", "r.json"])
            == 0
        )


def test_readme_links_the_documentation() -> None:
    readme = (REPO / "README.md").read_text()
    for page in ("docs/method.md", "docs/formats.md", "docs/cli.md"):
        assert page in readme
        assert (REPO / page).is_file()
