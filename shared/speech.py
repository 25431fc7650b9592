"""Facts of the utterance timeline that every stage shares."""
SAMPLE_RATE = 16000  # Hz: speech enters audio2bs at 16 kHz mono (the paper's rate)
FPS = 30.0  # blendshape and motor frames per second on the utterance timeline (the paper's rate)
NS = 1_000_000_000  # nanoseconds per second: every stamp on the wire is integer ns
