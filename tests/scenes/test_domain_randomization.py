"""Randomised training scenes: UV projections, pool models, black-body colours, instance ids in alpha."""

import numpy as np
import pytest

from scenes.asset_pool import AssetPool
from scenes.categories import generate_asset
from scenes.domain_randomization import DomainRandomization, build_randomized_scene, kelvin_rgb
from scenes.uv_mapping import box_uv, cylindrical_uv


@pytest.mark.parametrize("category", ["bottle", "can", "mug", "bowl"])
def test_cylindrical_uv_has_no_face_across_the_seam(category):
    asset = generate_asset(category, np.random.default_rng(2))
    uv = cylindrical_uv(asset.mesh)
    assert uv.shape == (len(asset.mesh.faces), 3, 2)
    side = np.abs(asset.mesh.face_normals[:, 1]) < 0.9  # flat caps are triangulated across the axis
    assert np.ptp(uv[side, :, 0], axis=1).max() < 0.5  # no side face interpolates through the whole texture
    np.testing.assert_allclose(uv[..., 1], np.asarray(asset.mesh.vertices)[asset.mesh.faces][..., 1] + 0.5, atol=1e-6)


def test_box_uv_projects_each_face_along_its_normal_axis():
    asset = generate_asset("camera", np.random.default_rng(0))
    uv = box_uv(asset.mesh)
    corners = np.asarray(asset.mesh.vertices)[asset.mesh.faces]
    axis = np.argmax(np.abs(asset.mesh.face_normals), axis=1)
    for a, keep in ((0, [1, 2]), (1, [0, 2]), (2, [0, 1])):
        np.testing.assert_allclose(uv[axis == a], corners[axis == a][..., keep] + 0.5, atol=1e-6)


def test_pool_models_are_reproducible_and_disjoint_between_pool_keys():
    a, b, other = AssetPool(5, 1, "tr", 3), AssetPool(5, 1, "tr", 3, cache_size=0), AssetPool(5, 2, "te", 3)
    np.testing.assert_array_equal(a.get("mug", 1).mesh.vertices, b.get("mug", 1).mesh.vertices)
    assert a.scale_m("mug", 1) == b.scale_m("mug", 1)
    assert a.get("mug", 1).model_name == "mug_tr00001"
    assert not np.array_equal(a.get("mug", 1).mesh.bounds, other.get("mug", 1).mesh.bounds)


def test_pool_model_index_inverts_the_model_name():
    pool = AssetPool(5, 1, "tr", 3)
    assert [pool.model_index("mug", pool.model_name("mug", k)) for k in range(3)] == [0, 1, 2]
    for name in ("mug_tr00003", "mug_te00001", "bowl_tr00001", "mug_tr1", "mug_tr-0001", "mug_tr"):
        with pytest.raises(ValueError, match="is not a mug model of this pool"):
            pool.model_index("mug", name)


def test_kelvin_colours_go_from_warm_to_cool():
    warm, daylight, cool = kelvin_rgb(2500), kelvin_rgb(6600), kelvin_rgb(9000)
    assert warm[0] == 1.0 and warm[2] < 0.4
    assert min(daylight) > 0.95
    assert cool[2] == 1.0 and cool[0] < 0.9


def test_randomized_scene_ids_are_consecutive_and_textures_fit_their_meshes():
    pool = AssetPool(0, 1, "tr", 4)
    params = DomainRandomization(textured_fraction=1.0)
    scene = build_randomized_scene(params, pool, np.random.SeedSequence(0, spawn_key=(7,)))
    assert [o.inst_id for o in scene.objects] == list(range(1, len(scene.objects) + 1))
    for obj in scene.objects:
        assert obj.texture is not None
        assert obj.texture.uv.shape == (len(obj.asset.mesh.faces), 3, 2)
        assert obj.texture.image_rgb.dtype == np.uint8
    again = build_randomized_scene(params, pool, np.random.SeedSequence(0, spawn_key=(7,)))
    assert [o.asset.model_name for o in again.objects] == [o.asset.model_name for o in scene.objects]
