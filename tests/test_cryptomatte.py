"""Cryptomatte in the EXR, decoded by a reader written here from the specification (v1.2), with
its own MurmurHash3_32, not by the writer's code: every tree's matte is where the one-sample
tree.id pass saw it (an independent sample), coverages add up as the specification says, the three layers partition the
same samples, and the header carries what a decoder needs."""
import json
import math
import struct

import numpy as np
import pytest

import clsway
from clsway.render import render_sequence
from clsway.scene import CameraKey, CameraSpec, RenderSpec

import exr_reader

W, H = 80, 45


def murmur3_32(data: bytes, seed: int = 0) -> int:
    """MurmurHash3_x86_32, from Austin Appleby's reference (public domain)."""
    c1, c2, mask = 0xCC9E2D51, 0x1B873593, 0xFFFFFFFF
    h = seed
    tail = len(data) & ~3
    for i in range(0, tail, 4):
        k = struct.unpack_from("<I", data, i)[0]
        k = (k * c1) & mask
        k = ((k << 15) | (k >> 17)) & mask
        k = (k * c2) & mask
        h ^= k
        h = ((h << 13) | (h >> 19)) & mask
        h = (h * 5 + 0xE6546B64) & mask
    k = 0
    rest = data[tail:]
    if len(rest) >= 3:
        k ^= rest[2] << 16
    if len(rest) >= 2:
        k ^= rest[1] << 8
    if len(rest) >= 1:
        k ^= rest[0]
        k = (k * c1) & mask
        k = ((k << 15) | (k >> 17)) & mask
        k = (k * c2) & mask
        h ^= k
    h ^= len(data)
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & mask
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & mask
    h ^= h >> 16
    return h


def spec_id(name: str) -> np.float32:
    """The specification's name -> float32 ID."""
    h = murmur3_32(name.encode("utf-8"))
    if ((h >> 23) & 0xFF) in (0, 255):
        h ^= 1 << 23
    return np.array([h], np.uint32).view(np.float32)[0]


def decode(header: dict, channels: dict, layer: str, name: str) -> np.ndarray:
    """A name's matte: the sum over the layer's ranks of the coverage where the rank's ID is the name's."""
    keys = [k.split("/")[1] for k in header if k.startswith("cryptomatte/") and k.endswith("/name") and header[k] == layer]
    assert len(keys) == 1, keys
    key = keys[0]
    assert header[f"cryptomatte/{key}/hash"] == "MurmurHash3_32"
    assert header[f"cryptomatte/{key}/conversion"] == "uint32_to_float32"
    manifest = json.loads(header[f"cryptomatte/{key}/manifest"])
    assert int(manifest[name], 16) == int(spec_id(name).view(np.uint32))
    target = spec_id(name)
    matte = np.zeros((H, W), np.float64)
    levels = sorted({k.split(".")[0] for k in channels if k.startswith(layer)})
    assert levels == [f"{layer}{i:02d}" for i in range(3)]  # 6 ranks
    for level in levels:
        for idc, covc in (("R", "G"), ("B", "A")):
            ids, cov = channels[f"{level}.{idc}"], channels[f"{level}.{covc}"]
            assert ids.dtype == np.float32 and cov.dtype == np.float32
            matte += np.where(ids.view(np.uint32) == target.view(np.uint32), cov, 0.0)
    return matte


def test_murmur3_matches_the_reference_vectors():
    assert murmur3_32(b"") == 0 and murmur3_32(b"hello") == 0x248BFA47 and murmur3_32(b"Hello, world!", 1234) == 0xFAF6CDB3


def crypto_scene():
    return clsway.Scene(scene=clsway.SceneInfo(name="crypto", seed=6),
                        time=clsway.TimeSpec(preroll=0.0, settle=0.0, wind_in=0.0, frames="1"),
                        trees=[clsway.TreeSpec(preset="conifer"), clsway.TreeSpec(preset="broadleaf")],
                        forest=clsway.ForestSpec(count=3, positions=[(-3, 0), (0, 0), (3, 0)]),
                        camera=CameraSpec(keys=[CameraKey(frame=1, position=(0, 4, 26), target=(0, 4, 0), fov=45.0)]),
                        render=RenderSpec(resolution=(W, H), spp=1, aov_spp=1, leaf_copies=1,
                                          aovs=["tree", "crypto"])).validate()


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    folder = tmp_path_factory.mktemp("crypto")
    scene = crypto_scene()
    cache = clsway.simulate(scene, folder / "cache", progress=False, checkpoint_minutes=0)
    render_sequence(scene, cache, str(folder / "c.####.exr"), progress=False, log=lambda _: None)
    header, channels = exr_reader.read(folder / "c.0001.exr")
    return scene, cache, header, channels


def test_every_trees_matte_is_where_tree_id_saw_it(rendered):
    _, cache, header, channels = rendered
    tree_id = channels["tree.id"]
    mattes = []
    for t in range(cache.topology.tree_count):
        matte = decode(header, channels, "CryptoObject", f"tree_{t:04d}")
        mattes.append(matte)
        assert matte.max() == 1.0 and (matte > 0).sum() > 20
        # tree.id is one more sample of each pixel, drawn apart: where it saw this tree the matte
        # is almost always > 0, and where the matte is whole (16 of 16) tree.id almost always agrees
        seen = tree_id == t + 1
        assert (matte[seen] > 0).mean() > 0.93     # measured 0.972-0.974: thin twigs are missed by all 16 at times
        assert (tree_id[matte == 1.0] == t + 1).mean() > 0.97  # measured 1.0
        # both estimate the tree's covered area: the matte's sum and tree.id's count agree to
        # within the count's own spread (one Bernoulli sample a pixel, of probability ~ the matte)
        spread = math.sqrt(float((matte * (1 - matte)).sum()))
        assert abs(matte.sum() - seen.sum()) < 4 * spread + 2, (matte.sum(), seen.sum(), spread)
    total = np.sum(mattes, axis=0)
    assert total.max() <= 1.0 + 1e-6
    # antialiased edges: partial coverage in 1/16 steps
    partial = (total > 0) & (total < 1)
    assert partial.sum() > 20 and np.allclose(total * 16, np.rint(total * 16), atol=1e-5)


def test_materials_and_species_partition_the_same_samples(rendered):
    scene, cache, header, channels = rendered
    objects = sum(decode(header, channels, "CryptoObject", f"tree_{t:04d}") for t in range(cache.topology.tree_count))
    materials = decode(header, channels, "CryptoMaterial", "bark") + decode(header, channels, "CryptoMaterial", "leaf")
    species = decode(header, channels, "CryptoAsset", "conifer") + decode(header, channels, "CryptoAsset", "broadleaf")
    np.testing.assert_allclose(materials, objects, atol=1e-6)
    np.testing.assert_allclose(species, objects, atol=1e-6)
    # both parts are seen (at this size no pixel is all leaf: leaves are smaller than a pixel)
    assert decode(header, channels, "CryptoMaterial", "leaf").max() > 0.2
    assert decode(header, channels, "CryptoMaterial", "bark").max() > 0.2
    assert decode(header, channels, "CryptoAsset", "conifer").max() == decode(header, channels, "CryptoAsset", "broadleaf").max() == 1.0


def test_lossy_compression_is_refused_with_crypto(tmp_path):
    scene = crypto_scene()
    cache = clsway.simulate(scene, tmp_path / "cache", progress=False, checkpoint_minutes=0)
    with pytest.raises(clsway.SceneError, match="dwaa is lossy"):
        render_sequence(scene, cache, str(tmp_path / "c.####.exr"), compression="dwaa", progress=False, log=lambda _: None)
    assert not list(tmp_path.glob("c.*.exr"))
