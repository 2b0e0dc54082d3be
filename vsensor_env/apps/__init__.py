"""Applications built on the library: the paper's reproduction, video in and out, RL helpers.
Import them from their modules (they pull in torch, OpenCV or matplotlib)."""
