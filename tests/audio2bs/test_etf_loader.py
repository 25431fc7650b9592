"""The 3D-ETF layout loader maps 52 ARKit columns by name onto our 33."""
import numpy as np
import soundfile as sf

from services.audio2bs.etf import load_etf
from shared.blendshapes import ARKIT_52, BLENDSHAPES, INDEX


def test_etf_clips_load_with_coefficients_mapped_by_name(tmp_path):
    rng = np.random.default_rng(0)
    for stem, emo_col in (("s01_happy", "mouthSmileLeft"), ("s01_sad", "mouthFrownLeft")):
        sf.write(tmp_path / f"{stem}.wav", rng.normal(0, 0.1, 22050).astype(np.float32), 22050)
        a = np.zeros((30, 52), np.float32)
        a[:, ARKIT_52.index(emo_col)] = 0.7
        a[:, ARKIT_52.index("tongueOut")] = 1.0  # not one of ours: dropped
        np.save(tmp_path / f"{stem}.npy", a)
    split = load_etf(tmp_path)
    assert len(split) == 2 and split.group[0] == split.group[1]
    happy = split.bs_of(0).astype(np.float32)
    assert happy.shape == (30, len(BLENDSHAPES))
    assert np.allclose(happy[:, INDEX["mouthSmileLeft"]], 0.7, atol=1e-3)
    assert happy.sum(1).max() < 0.71  # nothing else set
    assert split.emotion.tolist() == [1, 3]  # happy, sad
