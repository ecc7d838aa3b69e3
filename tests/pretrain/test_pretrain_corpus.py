"""monocloth synth-corpus: subjects drawn per index, written atomically, resumable."""

from __future__ import annotations

import json
import shutil

import pytest
from pretrain_fixtures import write_corpus

from monocloth_warp.cli.synth_corpus import subject_config
from monocloth_warp.data import load_subject

OPTIONS = dict(garments=("dress", "skirt", "tshirt_trousers"), frames=30, size=64, novel_views=0, quick=True)


def test_subject_depends_on_its_index_and_seed_only():
    assert subject_config(5, 0, **OPTIONS) == subject_config(5, 0, **OPTIONS)
    configs = [subject_config(i, 0, **OPTIONS) for i in range(8)]
    assert len({c.key() for c in configs}) == 8
    assert len({c.phenotype for c in configs}) == 8
    assert len({c.garment for c in configs}) > 1 and len({c.motion for c in configs}) > 1
    assert subject_config(5, 1, **OPTIONS) != subject_config(5, 0, **OPTIONS)
    # A straight walk is never left to a static camera.
    assert all(c.camera != "static" for c in configs if c.motion == "walk")


def test_corpus_has_distinct_bodies(tiny_corpus):
    manifest = json.loads((tiny_corpus / "corpus.json").read_text())
    assert [s["name"] for s in manifest["subjects"]] == ["subject_0000", "subject_0001"]
    a, b = (load_subject(tiny_corpus / s["name"]) for s in manifest["subjects"])
    assert len(a) == len(b) == 6 and a.frames.images.shape[1:3] == (32, 32)
    assert a.body.shape["phenotype"].tolist() != b.body.shape["phenotype"].tolist()
    drawn = subject_config(1, 0, **{**OPTIONS, "garments": ("tshirt_trousers",), "frames": 6, "size": 32})
    assert tuple(manifest["subjects"][1]["config"]["phenotype"].items()) == drawn.phenotype


def test_resume_redoes_a_killed_subject_and_skips_finished_ones(tiny_corpus, tmp_path):
    corpus = tmp_path / "corpus"
    shutil.copytree(tiny_corpus, corpus)
    kept = (corpus / "subject_0000" / "subject.json").stat().st_mtime_ns
    before = (corpus / "subject_0001" / "subject.json").read_text()
    # A run killed while writing subject 1: its hidden partial folder, no subject folder.
    shutil.rmtree(corpus / "subject_0001")
    (corpus / ".subject_0001.abc123.partial").mkdir()
    (corpus / ".subject_0001.abc123.partial" / "cameras.npz").write_bytes(b"half")
    assert write_corpus(corpus) == 0
    assert (corpus / "subject_0000" / "subject.json").stat().st_mtime_ns == kept
    assert (corpus / "subject_0001" / "subject.json").read_text() == before  # the same subject again
    assert not list(corpus.glob(".*partial"))


def test_a_folder_of_another_subject_is_a_one_line_error(tiny_corpus, tmp_path, capsys):
    corpus = tmp_path / "corpus"
    shutil.copytree(tiny_corpus, corpus)
    assert write_corpus(corpus, 2, "--seed", "7") == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "subject_0000: holds another subject" in err


@pytest.mark.parametrize(("option", "value", "expected"), [("--count", "0", "--count"), ("--jobs", "0", "--jobs"),
                                                           ("--garments", "cape", "--garments")])  # fmt: skip
def test_bad_options_are_one_line_errors(tmp_path, capsys, option, value, expected):
    from monocloth_warp.cli import main

    argv = ["synth-corpus", "--count", "1", "--out", str(tmp_path / "c"), option, value]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and expected in err


def test_a_corpus_is_any_folder_of_subjects(tmp_path):
    from monocloth_warp.training.pretrain import find_subjects

    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "subject.json").write_text("{}")
    for split in ("train", "test"):  # X-Humans: <subject>/<split>/TakeN/render/{cameras.npz,image/}
        take = tmp_path / "00016" / split / "Take1" / "render"
        (take / "image").mkdir(parents=True)
        (take / "cameras.npz").write_bytes(b"")
    (tmp_path / ".b.x.partial").mkdir()
    (tmp_path / ".b.x.partial" / "subject.json").write_text("{}")
    (tmp_path / "notes").mkdir()
    assert find_subjects(tmp_path) == [tmp_path / "00016" / "train" / "Take1", tmp_path / "a"]
