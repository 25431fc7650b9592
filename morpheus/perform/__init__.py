"""`morpheus perform`: a sentence spoken with emotion by the head (or the twin), end to end."""
