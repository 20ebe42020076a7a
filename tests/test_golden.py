"""The golden figures of ``tests/golden/golden.json`` (a tiny SUMO run, every model's loss and
gradient on a fixed batch, a rendered table) are reproduced exactly; regenerate them with
``python -m tests.golden.regen`` after a deliberate change and say why in the commit."""

import json

import pytest

from tests.golden import regen


@pytest.fixture(scope="module")
def golden():
    return json.loads(regen.GOLDEN.read_text())


def test_sumo_run_is_byte_stable(golden, tmp_path):
    assert regen.diff(golden["sumo"], regen.sumo_figures(tmp_path)) == []


def test_model_losses_and_gradients_are_stable(golden):
    assert regen.diff(golden["models"], regen.model_figures()) == []


def test_rendered_table_is_stable(golden, tmp_path):
    assert regen.diff(golden["tables"], regen.table_figures(tmp_path)) == []
