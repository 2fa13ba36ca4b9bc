"""Seeded runs give the same trial tables as when the digest was stored.

A refactor must not change a seeded run by a single bit. The digest of a short seeded
session (the paper's thresholds) and of a short two-subject study job (calibrated
thresholds, generated profile) is kept in ``tests/data/seeded-digest.json``. Refresh it only
when a change of behaviour is intended:

    XRM_REFRESH_DIGEST=1 .venv/bin/python -m pytest tests/test_seeded_digest.py
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from xrm_teleop.experiment.protocol import load_protocol
from xrm_teleop.experiment.session import SessionOptions, run_session
from xrm_teleop.experiment.study import find_profiles, run_job, study_jobs

DIGEST_FILE = Path(__file__).parent / "data" / "seeded-digest.json"


def table_digest(path: Path) -> str:
    """SHA-256 of a trial table's columns (names, then values), ignoring file metadata."""
    table = pq.read_table(path)
    h = hashlib.sha256()
    for name in table.column_names:
        h.update(name.encode())
        for buffer in table.column(name).combine_chunks().buffers():
            if buffer is not None:
                h.update(buffer.to_pybytes())
    return h.hexdigest()


def folder_digests(folder: Path) -> dict[str, str]:
    return {p.name: table_digest(p) for p in sorted(Path(folder).glob("*.parquet"))}


def seeded_runs(tmp: Path) -> dict[str, dict[str, str]]:
    session = run_session(
        SessionOptions(
            subject="sim-02",
            input_spec="sim:sim-02",
            subjects_dir=tmp / "session",
            seed=7,
            non_interactive=True,
            task_seconds=15.0,
            rerun=False,
            quiet=True,
        )
    )
    protocol = load_protocol(None)
    jobs = study_jobs(
        protocol, find_profiles(["sim-04"]), tmp / "study", seed=11, task_seconds=15.0, rerun=False
    )
    study = run_job(jobs[0])
    return {"session": folder_digests(session.folder), "study": folder_digests(Path(study.folder))}


def test_seeded_trial_tables_match_the_stored_digest(tmp_path):
    got = seeded_runs(tmp_path)
    if os.environ.get("XRM_REFRESH_DIGEST"):
        # a refresh records; comparing with what it just wrote could not fail: skip instead
        DIGEST_FILE.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
        pytest.skip(f"{DIGEST_FILE.name} refreshed (XRM_REFRESH_DIGEST): nothing compared")
    stored = json.loads(DIGEST_FILE.read_text())
    for run, tables in stored.items():
        assert sorted(got[run]) == sorted(tables), f"{run}: different trial files"
        for name, digest in tables.items():
            assert got[run][name] == digest, f"{run}/{name}: trial table changed"
