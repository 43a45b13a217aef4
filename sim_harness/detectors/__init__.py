"""Detector data, training, export and evaluation (the models themselves live in models/)."""
