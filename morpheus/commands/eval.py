"""Evaluate a model on held-out data; the last line is one JSON object of its figures."""
from morpheus.commands._dispatch import make_verb

add_arguments, run = make_verb("eval", "EVAL", ("services.inverse.train_cli",
                                                "services.audio2bs.train_cli",
                                                "morpheus.perform.loop_eval",
                                                "morpheus.babbling.curve",
                                                "morpheus.expressions.evaluate",
                                                "morpheus.expressions.templates"))
