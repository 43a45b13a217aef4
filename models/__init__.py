"""The trained detectors (ONNX, each with its JSON card), shipped as the package data
``onboard.models``. The code that trains and evaluates them is ``sim_harness.detectors``."""
