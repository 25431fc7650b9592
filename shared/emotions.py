"""Emotion labels, shared by audio2bs, the corpus generator and the messages."""
EMOTIONS: tuple[str, ...] = ("neutral", "happy", "angry", "sad", "fear", "disgust", "surprise")
EMOTION_INDEX = {e: i for i, e in enumerate(EMOTIONS)}
AUTO = "auto"  # let audio2bs recognise the emotion from the audio
EMOTION_CONTROLS: tuple[str, ...] = EMOTIONS + (AUTO,)
