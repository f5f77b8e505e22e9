"""labcl_ros.harness.inference: the model the benchmark times."""

from __future__ import annotations

from labcl_ros.detector import default_model_path
from labcl_ros.harness.inference import InferenceBenchOptions, choose_model


def test_default_is_the_shipped_model(tmp_path):
    choice = choose_model(InferenceBenchOptions(), tmp_path)
    assert choice.checkpoint == default_model_path() and choice.checkpoint.is_file()
    assert choice.weights == f"shipped model {default_model_path().name}"
