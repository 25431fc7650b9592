"""The digital twin: virtual servo boards, a face model and a camera."""
