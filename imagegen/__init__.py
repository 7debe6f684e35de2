"""An image generator independent of :mod:`testbed.camera`, for judging the localiser.

The localiser must not be measured only on frames of the renderer it was developed against.
This package draws the same printed sheets through a different code path: the SVG sheets of
``patterns/`` are parsed and rasterised (:mod:`imagegen.sheets`), and every pixel is ray-cast
(:mod:`imagegen.render`) through a pinhole camera with Brown distortion onto the floor, the
landmark cards and cylindrical E-puck bodies 53 mm tall, super-sampled, then passed through a
lens blur, motion blur, vignetting, a light gradient, shot and read noise, gamma, 8-bit
quantisation and JPEG. :mod:`imagegen.conditions` holds the named benchmark conditions (webcam
resolutions, blur, dim light, hard lenses) and draws random scenes from them.

Nothing here imports from ``testbed`` except in :mod:`imagegen.evaluate`, which runs the
project's calibration and localiser on the frames and scores them against the truth.
"""
