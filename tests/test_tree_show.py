"""``paperbot tree show``: the outline read from the XML is the tree the loader builds, drawn by name."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import cv2
import pytest

from tests.helpers import CLI
from trees.loader import load_tree
from trees.outline import render_outline, to_dot, tree_outline
from trees.registry import resolve_tree_file, skill_nodes


@pytest.mark.parametrize("task", ["airplane", "gripper"])
def test_the_outline_has_the_loaders_nodes_paths_and_kinds(task):
    path = resolve_tree_file(task)
    built = load_tree(path, skill_nodes())

    def shape(node):
        return (node.name, type(node).__name__, [shape(c) for c in node.children])

    def outline_shape(node):
        return (node.path, node.kind, [outline_shape(c) for c in node.children])

    assert outline_shape(tree_outline(path)) == shape(built)


def test_tree_show_draws_names_kinds_ports_and_the_subtree_each_part_came_from():
    result = subprocess.run(CLI + ["tree", "show", "gripper"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[0] == "gripper_run  [Sequence]"
    assert "├── prepare_cell_retry  [RetryUntilSuccessful]  num_attempts=3" in lines
    assert "│   └── prepare_cell_timeout  [Timeout]  msec=120000" in lines
    assert any(line.endswith("cut_sheet  [Cut]  design={design}") for line in lines)
    assert any(
        "cut_place_pull  [Sequence]  <- SubTree build (CutPlacePull, design={design}, trial={trial})" in line
        for line in lines
    )
    assert not any("gripper_run.run_all_trials" in line for line in lines)  # names, not paths
    assert len(lines) == len(tree_outline(resolve_tree_file("gripper")).walk())


def test_tree_show_png_is_drawn_by_graphviz(tmp_path):
    target = tmp_path / "gripper.png"
    result = subprocess.run(
        CLI + ["tree", "show", "gripper", "--png", str(target)], capture_output=True, text=True, timeout=120
    )
    if result.returncode != 0 and "not installed" in result.stderr and not os.environ.get("CI"):
        pytest.skip(result.stderr.strip())
    assert result.returncode == 0, result.stderr
    image = cv2.imread(str(target))
    assert image is not None and image.shape[0] > 300 and image.shape[1] > 600
    assert (image < 128).mean() > 0.01  # boxes, edges and text were drawn


def test_tree_show_png_without_graphviz_is_one_line_saying_how_to_install_it(tmp_path):
    bare = tmp_path / "bin"  # a PATH with no dot on it
    bare.mkdir()
    result = subprocess.run(
        CLI + ["tree", "show", "airplane", "--png", str(tmp_path / "a.png")],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PATH": str(bare)},
    )
    assert result.returncode != 0
    assert result.stderr.count("\n") == 1 and "apt install graphviz" in result.stderr
    assert not (tmp_path / "a.png").exists()


def test_the_dot_source_names_every_node_once():
    outline = tree_outline(resolve_tree_file("airplane"))
    dot = to_dot(outline)
    assert dot.count(" -> ") == len(outline.walk()) - 1
    assert render_outline(outline).count("\n") == len(outline.walk()) - 1
    assert Path(resolve_tree_file("airplane")).is_file()
