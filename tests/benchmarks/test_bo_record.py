"""benchmarks/bo_record.py reads a run folder's config as data: a config naming a module outside the library
(its imports, a _target_) is refused by name before anything is built or imported."""

import pytest
import yaml


@pytest.mark.parametrize("field", ["imports", "target"])
def test_a_run_config_naming_a_foreign_module_is_refused(tmp_path, load_benchmark, field, monkeypatch):
    marker = tmp_path / "imported"
    (tmp_path / "evil_mod.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    config = (
        {"imports": ["evil_mod"]} if field == "imports" else {"method": {"schedule": {"_target_": "evil_mod.Schedule"}}}
    )
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text(yaml.safe_dump(config))
    with pytest.raises(ValueError, match="config.yaml names modules outside torchrl_fpo"):
        load_benchmark("bo_record").record(run)
    assert not marker.exists()
