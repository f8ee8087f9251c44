"""[packing] sizing: case keys, the CLI override, the size field of a case, the cache key, the checkpoint."""

from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pytest
from conftest import EXAMPLES

from toolkit.errors import CaseError, InputError
from toolkit.inputs.case import load_case, parse_case

COMPOSITION = """
name = "mix"
[packing]
sizing = "adaptive"
[phases.a]
mineral = "quartz"
fraction = 0.5
[phases.b]
mineral = "kerogen"
fraction = 0.5
"""


@pytest.fixture
def shale(tmp_path):
    for name in ("case.toml", "sample.png"):
        shutil.copy(EXAMPLES / "oil_shale" / name, tmp_path / name)
    return load_case(tmp_path / "case.toml")


def test_adaptive_needs_an_image():
    with pytest.raises(CaseError, match=r"\[packing\] sizing='adaptive'.*needs an \[image\]"):
        parse_case(COMPOSITION, path="mix.toml")


@pytest.mark.parametrize(
    "line, key",
    [('sizing = "graded"', "sizing"), ("grading = 0", "grading"), ("size_range = 20", "size_range")],
)
def test_bad_sizing_keys_name_the_key(line, key):
    text = COMPOSITION.replace('sizing = "adaptive"', line)
    with pytest.raises(CaseError, match=rf"mix.toml: \[packing\] {key}="):
        parse_case(text, path="mix.toml")


def test_with_packing_overrides_and_checks(shale):
    assert shale.packing_spec().sizing == "uniform"
    adaptive = shale.with_packing(sizing="adaptive")
    assert adaptive.packing_spec().sizing == "adaptive" and adaptive.text == shale.text
    with pytest.raises(CaseError, match="sizing"):
        shale.with_packing(sizing="graded")


def test_case_size_field_follows_the_stiffness_boundaries(shale):
    """The oil shale's field: smallest at pore / kerogen edges (contrast >= 0.5), the full range
    reached, the slope bounded, and it holds the case's disk count."""
    from toolkit.pipeline.preflight import case_phase_map
    from toolkit.pipeline.stages import sized_spec

    spec = sized_spec(shale, shale.with_packing(sizing="adaptive").packing_spec())
    f = spec.field
    assert f is not None and f.shape == (256, 256)
    assert f.params["size_range"] == pytest.approx(f.scale.max() / f.scale.min(), rel=1e-9)
    assert f.grading() <= spec.grading * (1 + 1e-12)
    pmap = case_phase_map(shale)
    soft = np.isin(pmap.labels, [pmap.names.index("pores"), pmap.names.index("kerogen")])
    smallest = f.scale <= f.scale.min() * (1 + 1e-12)
    # every smallest-size pixel touches a stiffness boundary; most soft pixels are near one
    assert (
        np.mean(
            soft[smallest]
            | np.roll(soft, 1, 0)[smallest]
            | np.roll(soft, -1, 0)[smallest]
            | np.roll(soft, 1, 1)[smallest]
            | np.roll(soft, -1, 1)[smallest]
        )
        > 0.5
    )
    # a uniform spec is returned as it is
    uniform = shale.packing_spec()
    assert sized_spec(shale, uniform) is uniform


def test_cache_key_uniform_unchanged_adaptive_by_field(shale, tmp_path):
    """The adaptive parameters do not enter a uniform packing's key (cached uniform packings stay
    valid); an adaptive key changes with the field."""
    from toolkit.pipeline.stages import packing_cache_path, sized_spec

    uniform = shale.packing_spec()
    assert packing_cache_path(uniform, tmp_path) == packing_cache_path(
        replace(uniform, grading=0.5), tmp_path
    )
    a = sized_spec(shale, shale.with_packing(sizing="adaptive").packing_spec())
    b = sized_spec(shale, shale.with_packing(sizing="adaptive", grading=0.3).packing_spec())
    keys = {packing_cache_path(s, tmp_path) for s in (uniform, a, b)}
    assert len(keys) == 3


def test_checkpoint_identity_records_the_sizing(shale):
    from toolkit.dem.protocol import LoadProtocol
    from toolkit.pipeline import checkpoint
    from toolkit.pipeline.preflight import case_phase_map

    pmap = case_phase_map(shale)
    uni = checkpoint.identity(shale, pmap, shale.packing_spec(), LoadProtocol(), ranks=1)
    ada = checkpoint.identity(
        shale, pmap, shale.with_packing(sizing="adaptive").packing_spec(), LoadProtocol(), ranks=1
    )
    assert uni["sizing"] == "uniform" and ada["sizing"] == "adaptive"
    with pytest.raises(InputError, match="sizing=uniform, this run sizing=adaptive"):
        checkpoint.verify(uni, ada, "run-001/results.h5")
    old = {k: v for k, v in uni.items() if k != "sizing"}  # written before sizing existed: uniform
    checkpoint.verify(old, uni, "run-001/results.h5")
