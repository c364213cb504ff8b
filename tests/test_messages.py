"""Bad input gets one clear line: a corrupt model file (without PyTorch's advice to unpickle it
anyway), and a log path that cannot be a file (naming log.path)."""

from __future__ import annotations

import collections
import os
import pickle
import warnings
from pathlib import Path

import pytest
import torch

from companion import cli
from companion.config import ConfigError, load_service_config
from companion.planning.gnn import ModelError, load_model

MODEL = Path(__file__).parents[1] / "models" / "gnn-72x36.pt"


class _Foreign:
    pass


def _corrupt_files(tmp_path: Path) -> dict[str, Path]:
    good = MODEL.read_bytes()
    files = {"random": os.urandom(600), "truncated": good[: len(good) // 2], "empty": b"",
             "flipped": good[:200] + bytes([good[200] ^ 0xFF]) + good[201:],
             "foreign-pickle": pickle.dumps(collections.OrderedDict(a=1))}
    out = {k: tmp_path / f"{k}.pt" for k in files}
    for k, data in files.items():
        out[k].write_bytes(data)
    torch.save({"header": _Foreign(), "genome": torch.zeros(3)}, tmp_path / "object.pt")
    out["object"] = tmp_path / "object.pt"
    return out


def test_a_corrupt_model_file_is_one_line_without_torchs_unpickling_advice(tmp_path: Path) -> None:
    for name, path in _corrupt_files(tmp_path).items():
        with warnings.catch_warnings():
            warnings.simplefilter("error")            # torch's pickle-protocol warning must not leak either
            with pytest.raises(ModelError) as err:
                load_model(path)
        msg = str(err.value)
        assert str(path) in msg and "\n" not in msg, (name, msg)
        low = msg.lower()
        assert "weights_only" not in low and "trust" not in low and "can still be loaded" not in low, (name, msg)


def test_the_cli_reports_a_corrupt_model_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = _corrupt_files(tmp_path)["random"]
    cfg = tmp_path / "svc.toml"
    cfg.write_text(f'[planner]\nname = "gnn"\nmodel = "{bad}"\n[log]\npath = "{tmp_path}/f.jsonl"\n'
                   f'[mavlink]\nurl = "udpout:127.0.0.1:9"\n')
    assert cli.main(["run", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err.strip()
    assert str(bad) in err and len(err.splitlines()) == 1 and "weights_only" not in err, err


def test_a_bad_log_path_names_the_field(tmp_path: Path) -> None:
    (tmp_path / "afile").write_text("x")
    for bad, why in ((str(tmp_path), "is a directory"), (f"{tmp_path}/afile/flight.jsonl", "not a directory"),
                     (f"{tmp_path}/afile/sub/flight.jsonl", "not a directory"), ("", "is empty")):
        cfg = tmp_path / "svc.toml"
        cfg.write_text(f'[log]\npath = "{bad}"\n')
        with pytest.raises(ConfigError, match=r"log\.path") as err:
            load_service_config(cfg)
        assert why in str(err.value)
    assert load_service_config(None, **{"log.path": f"{tmp_path}/new/dir/flight.jsonl"}).log.path.endswith("jsonl")
