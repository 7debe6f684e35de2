"""Overhead camera: camera model, renderer, image effects, timing and camera sources."""
