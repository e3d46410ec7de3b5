"""benchmarks/scoring.py: how it splits the A = 0 error by depth region."""

import types

from bench_util import load_benchmark
import imageio.v3 as iio
import numpy as np
import pytest


@pytest.fixture(scope='module')
def scoring():
  return load_benchmark('scoring')


def test_depth_edges_mark_silhouettes_and_jumps_but_not_slopes(scoring):
  depth = np.full((20, 30), np.nan)
  depth[5:15, 5:12] = 2.0  # an object against no surface
  depth[5:15, 12:20] = np.linspace(2.0, 2.1, 8)  # a gentle slope beside it
  depth[5:15, 20:25] = 3.0  # a 43 % jump behind the slope's end
  edges = scoring.depth_edges(depth, width=1, jump=0.1)
  # The silhouette's outline, 1 px either side.
  assert edges[4, 8] and edges[5, 8] and edges[6, 8]
  assert not edges[7, 8] and not edges[2, 8]
  # The slope (1.4 % per pixel) is no edge; the jump at column 19/20 is.
  assert not edges[10, 14] and not edges[10, 17]
  assert edges[10, 18] and edges[10, 19] and edges[10, 20] and edges[10, 21]
  assert not edges[10, 22]
  assert not edges[0, 0]


def test_region_scores_pool_the_error_by_region(scoring, tmp_path):
  depth = np.full((1, 16, 16), np.nan)
  depth[0, 4:12, 4:12] = 2.0
  truth = np.zeros((1, 16, 16, 3), np.float32)
  render = np.zeros((16, 16, 3), np.float32)
  edges = scoring.depth_edges(depth[0])
  render[edges] = 0.2  # edge error 0.04 -> 13.98 dB, surfaces exact
  step_dir = tmp_path / 'eval' / 'step_7'
  step_dir.mkdir(parents=True)
  iio.imwrite(step_dir / 'r_0.png', np.round(render * 255).astype(np.uint8))
  test = types.SimpleNamespace(depths=depth, names=['r_0.png'], images=truth)
  scores = scoring.region_scores(str(tmp_path), 7, test, str(tmp_path))
  assert scores['a0_edge_psnr'] == pytest.approx(-10 * np.log10(0.04))
  assert scores['a0_surface_psnr'] == np.inf
  inner = np.isfinite(depth[0]) & ~edges
  assert scores['a0_surface_fraction'] == inner.sum() / 256
