"""The trained model as inference holds it: one typed value (``GestureModel``) with the stage-2 module and
params, the stage-1 part VAEs as a motion codec, the feature spec and the speakers; ``load_model`` builds
it from a ``magjax train mmag`` workdir without the training machinery (no optimiser, no loop)."""
