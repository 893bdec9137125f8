"""The BA grid's size per image and the downsampled views the flow, tracking and stereo run on."""

import numpy as np
import pytest

from mvrope.slam.grid import FlowView, Grid, auto_grid_factor
from mvrope.slam.slam_types import SlamConfig
from mvrope.types import Intrinsics

VGA = Intrinsics(554.26, 554.26, 319.5, 239.5, 640, 480)
QVGA = Intrinsics(277.13, 277.13, 159.5, 119.5, 320, 240)
EUROC = Intrinsics(458.65, 457.30, 367.2, 248.4, 752, 480)


@pytest.mark.parametrize("width, factor", [(320, 8), (384, 8), (385, 16), (640, 16), (752, 16), (768, 16),
                                           (1280, 32)])
def test_the_grid_is_at_most_48_cells_wide(width, factor):
    assert auto_grid_factor(width) == factor


def test_downsampling_per_image_size():
    assert SlamConfig().downsampling_for(VGA) == (1, 2, 2)      # accurate: full-res flow, 320 px tracking
    assert SlamConfig().downsampling_for(QVGA) == (1, 1, 1)     # tracking never below 320 px
    assert SlamConfig.fast().downsampling_for(VGA) == (2, 2, 2)
    assert SlamConfig.reference().downsampling_for(VGA) == (1, 1, 1)
    assert SlamConfig.reference().grid_for(VGA).factor == 8
    assert SlamConfig().grid_for(VGA).factor == 16


@pytest.mark.parametrize("intrinsics", [VGA, EUROC])
@pytest.mark.parametrize("factor", [2, 4])
def test_a_point_projects_to_the_same_cell_in_every_view(intrinsics, factor):
    """Closed form: a 3D point's pixel in the full image, (x + 0.5) / f - 0.5 in the f-times
    smaller view, and the same grid coordinates through either view's grid."""
    grid = Grid.from_intrinsics(intrinsics, 16)
    view = FlowView.for_grid(intrinsics, grid, factor)
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.2, 0.2, 50), rng.uniform(0.5, 2.0, 50)])
    full = (intrinsics.K @ X.T).T
    full = full[:, :2] / full[:, 2:]
    small = (view.K @ X.T).T
    small = small[:, :2] / small[:, 2:]
    np.testing.assert_allclose(small, (full + 0.5) / factor - 0.5, atol=1e-9)
    np.testing.assert_allclose(view.grid.to_grid(small), grid.to_grid(full), atol=1e-9)


def test_the_view_image_is_the_block_mean_and_depth_goes_back_per_block():
    grid = Grid.from_intrinsics(EUROC, 16)
    view = FlowView.for_grid(EUROC, grid, 2)
    image = np.arange(480 * 752, dtype=np.float32).reshape(480, 752)
    small = view.image(image)
    assert small.shape == (240, 376)
    np.testing.assert_allclose(small[3, 5], image[6:8, 10:12].mean())
    depth = np.random.default_rng(1).uniform(0.5, 2.0, (240, 376)).astype(np.float32)
    back = view.full_depth(depth, 480, 752)
    assert back.shape == (480, 752)
    np.testing.assert_array_equal(back[6:8, 10:12], depth[3, 5])


def test_a_downsampling_that_does_not_divide_the_grid_factor_is_refused():
    with pytest.raises(ValueError, match="must divide the grid factor"):
        FlowView.for_grid(VGA, Grid.from_intrinsics(VGA, 8), 3)


def test_the_tracking_flow_preset_is_checked_and_the_fast_profile_tracks_with_ultrafast():
    from mvrope.errors import MvropeError

    assert SlamConfig().track_flow_preset == "medium"
    assert SlamConfig.fast().track_flow_preset == "ultrafast"
    with pytest.raises(MvropeError, match="track_flow_preset 'slow'"):
        SlamConfig(track_flow_preset="slow")
