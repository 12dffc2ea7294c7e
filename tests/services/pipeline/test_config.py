"""The one job configuration: defaults plus overrides, validation naming the field, the stored form."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from services.io.likelihoods import read_likelihoods
from services.pipeline.config import CONFIG_NAMES, LibraryRef, PipelineConfig, job_chunks, job_config


def test_defaults_have_one_chunk_size():
    c = job_config()
    assert c.chunk_size == c.preprocess.chunk_frames == 25
    assert job_config(chunk_size=7).preprocess.chunk_frames == 7
    assert job_chunks(range(10), job_config(chunk_size=4)) == [[0, 1, 2, 3], [4, 5, 6, 7], [8, 9]]
    assert "chunk_size" not in c.to_dict()


def test_overrides_merge_into_the_defaults():
    c = job_config("single", {"verify": {"keep": 30}, "preprocess": {"warmup_frames": 4}, "keep_candidates": 5}, seed=3)
    assert (c.verify.keep, c.preprocess.warmup_frames, c.keep_candidates, c.seed) == (30, 4, 5, 3)
    assert c.verify.dt_cap_px == 20.0 and c.preprocess.voxel_size_m == 0.03  # the rest stays default


def test_the_stored_form_round_trips():
    lib = LibraryRef("/data/lib.ptlib", "ab" * 8)
    c = job_config("single", {"hypotheses": {"n_best": 100}, "verify": {"mesh": [6, 10]}}, library=lib, chunk_size=9)
    doc = json.loads(json.dumps(c.to_dict()))
    assert doc["stages"] == ["preprocess", "hypotheses", "verify", "track"]
    back = PipelineConfig.from_dict(doc)
    assert back.to_dict() == doc and back.verify.mesh == (6, 10) and back.library_hash == "ab" * 8


def test_documents_stored_before_one_chunk_field_still_read():
    doc = job_config(chunk_size=10).to_dict()
    assert PipelineConfig.from_dict(dict(doc, chunk_size=10)).chunk_size == 10
    old = dict(doc, chunk_size=12)
    old["preprocess"] = {k: v for k, v in doc["preprocess"].items() if k != "chunk_frames"}
    assert PipelineConfig.from_dict(old).chunk_size == 12
    with pytest.raises(ValueError, match=r"chunk_size \(12\) disagrees with preprocess.chunk_frames \(10\)"):
        PipelineConfig.from_dict(dict(doc, chunk_size=12))


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"verify": {"kep": 1}}, r"unknown verify parameter\(s\): kep; expected some of .*keep"),
        ({"bogus": 1}, r"unknown configuration parameter\(s\): bogus"),
        ({"verify": 3}, "verify must be an object of parameters"),
        ({"preprocess": {"chunk_frames": True}}, "preprocess.chunk_frames must be an integer, got True"),
        ({"preprocess": {"chunk_frames": 0}}, "preprocess.chunk_frames must be >= 1"),
        ({"verify": {"dt_cap_px": "far"}}, "verify.dt_cap_px must be a finite number, got 'far'"),
        ({"verify": {"mesh": [8]}}, "verify.mesh must have 2 entries"),
        ({"hypotheses": {"n_best": 1.5}}, "hypotheses.n_best must be an integer"),
        ({"track": {"max_step_m": -1}}, "track.max_step_m must be positive"),
        ({"keep_candidates": 0}, "keep_candidates must be a positive integer"),
        (
            {"hypotheses": {"preprocess_pixels_per_metre": 80.0}},
            r"hypotheses.preprocess_pixels_per_metre \(80\) must equal preprocess.target_pixels_per_metre \(87\)",
        ),
        ({"preprocess": {"scale_mode": "height"}}, "needs preprocess.scale_mode 'pixels_per_metre'"),
    ],
)
def test_bad_overrides_are_refused_naming_the_field(overrides, message):
    with pytest.raises(ValueError, match=message):
        job_config("single", overrides)


def test_unknown_configuration_names_are_refused():
    with pytest.raises(ValueError, match="unknown configuration 'bogus'; expected one of single, s-det, s-det-pred"):
        job_config("bogus")
    assert CONFIG_NAMES == ("single", "s-det", "s-det-pred", "st-det-pred", "papf")


def test_the_temporal_configurations_need_a_library_and_keep_every_verified_hypothesis():
    c = job_config("s-det-pred")
    assert c.temporal_stage and c.predicts and c.verify.keep == c.verify.max_hypotheses == 300
    assert job_config("s-det").temporal_stage and not job_config("s-det").predicts
    assert not job_config("single").temporal_stage and job_config("single").verify.keep == 20
    assert job_config("s-det", {"verify": {"keep": 50}}).verify.keep == 50
    with pytest.raises(ValueError, match=r"'s-det' chooses among verified hypotheses over time and needs an exemplar"):
        job_config("s-det").check_available()
    with pytest.raises(ValueError, match=r"'st-det-pred' chooses among verified hypotheses over time and needs an"):
        job_config("st-det-pred").check_available()
    assert job_config("st-det-pred").textured and not job_config("s-det-pred").textured
    assert not job_config("st-det-pred", {"texture": {"adapt_texture": False}}).textured
    with pytest.raises(ValueError, match=r"temporal\.window must be an integer of at least 2"):
        job_config("s-det", {"temporal": {"window": 1}})


def test_the_configuration_stores_the_motion_model_and_the_temporal_parameters():
    c = job_config("s-det-pred", {"temporal": {"predictions": 50}})
    d = c.to_dict()
    assert d["temporal"]["predictions"] == 50 and d["motion"]["provenance"]["clips"]
    back = PipelineConfig.from_dict(d)
    assert back.temporal == c.temporal and back.name == "s-det-pred"
    assert back.motion.to_dict() == c.motion.to_dict()


def test_results_stored_before_the_temporal_stage_read_back_as_single():
    old = job_config("single").to_dict()
    del old["temporal"], old["motion"]
    old["name"] = "s-det"
    assert PipelineConfig.from_dict(old).name == "single"


def test_the_pre_processing_scale_carries_over_to_hypothesis_generation():
    c = job_config("single", {"preprocess": {"target_pixels_per_metre": 70.0}})
    assert c.hypotheses.preprocess_pixels_per_metre == 70.0
    c = job_config("single", {"preprocess": {"scale_mode": "height"}, "hypotheses": {"scale_source": "geometry"}})
    assert c.hypotheses.scale_source == "geometry"


def test_the_clustering_threshold_comes_from_the_likelihood_fit_unless_overridden():
    fit = replace(read_likelihoods(), expand_margin=2.5)
    assert job_config(likelihoods=fit).verify.expand_margin == 2.5
    assert job_config(likelihoods=fit, overrides={"verify": {"expand_margin": 0.5}}).verify.expand_margin == 0.5
    assert job_config(likelihoods=replace(fit, expand_margin=None)).verify.expand_margin == 1.0
    assert job_config().verify.expand_margin == read_likelihoods().expand_margin


def test_a_library_needs_its_hash():
    with pytest.raises(ValueError, match="library_hash must be given exactly when library is"):
        PipelineConfig(library="/x")
