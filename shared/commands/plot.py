"""Pictures for people: motor sweeps, babbling poses, blendshapes, training curves."""
from shared.commands._dispatch import make_verb

add_arguments, run = make_verb("plot", "PLOTS", ("services.vision.plots", "services.inverse.plots",
                                                 "services.audio2bs.plots"))
