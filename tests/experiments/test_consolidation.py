"""ConsolidationSetting: the settings the consolidation tuning tries, parsed and checked by name."""

from __future__ import annotations

import pytest

from curio.experiments import ConsolidationSetting, tune_consolidation


def test_settings_parse_round_trip_and_name():
    s = ConsolidationSetting.parse("150:0.03:0.99:0.2")
    assert (s.epochs, s.lr, s.lr_decay, s.holdout) == (150, 0.03, 0.99, 0.2)
    assert ConsolidationSetting.parse(s.name) == s
    assert ConsolidationSetting.parse("none") == ConsolidationSetting(0) and ConsolidationSetting(0).name == "none"
    assert ConsolidationSetting.parse("100:1e-2:0.98:0").lr == pytest.approx(0.01)
    m = ConsolidationSetting.parse("150:0.03:0.99:0:16")
    assert (m.min_pushes, m.name) == (16, "150:0.03:0.99:0:16") and ConsolidationSetting.parse(m.name) == m
    assert s.min_pushes == 1 and ConsolidationSetting.parse("150:0.03:0.99:0.2:1") == s  # 1: the old names


@pytest.mark.parametrize("text, field", [("150:0.03:0.99", "EPOCHS:LR:LR_DECAY:HOLDOUT"), ("x:0.03:0.99:0", "EPOCHS"),
                                         ("150:0:0.99:0", "lr"), ("150:0.03:1.5:0", "lr_decay"),
                                         ("150:0.03:0.99:1", "holdout"), ("150:nan:0.99:0", "EPOCHS:LR"), ("150:1e:0.99:0", "bad consolidation setting"), ("", "EPOCHS"),
                                         ("150:0.03:0.99:0:0", "min_pushes"), ("150:0.03:0.99:0:x", "MIN_PUSHES"),
                                         ("150:0.03:0.99:0:16:2", "MIN_PUSHES")])
def test_bad_settings_are_refused_by_name(text, field):
    with pytest.raises(ValueError, match=field):
        ConsolidationSetting.parse(text)


def test_bad_setting_fields_and_inputs():
    with pytest.raises(ValueError, match="epochs"):
        ConsolidationSetting(-1)
    with pytest.raises(ValueError, match="epochs"):
        ConsolidationSetting(True)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="string"):
        ConsolidationSetting.parse(150)  # type: ignore[arg-type]
    with pytest.raises(FileNotFoundError, match="config.json"):
        tune_consolidation("/nonexistent/run", [ConsolidationSetting(1)], progress=False)
