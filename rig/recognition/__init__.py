"""Expression recognition from 9 blue stickers (docs/design.md section 5; docs/recognition.md).

- `face_geometry`: the 9-point face model, expression offsets, normalisation, built-in prototypes
- `synthetic`: the rendered sticker face (pose, light, blur, noise, hue, simulated users)
- `sources`: webcam, video file and synthetic frame sources behind one interface
- `grabber`: the capture thread that keeps only the newest frame and reopens lost sources
- `tracking`: HSV threshold, blobs, labelling, partial tracking
- `recognizer`: weighted distance to prototypes -> intensities
- `prototypes`, `calibration`, `calibrate_cli`: per-user calibration files, the wizard, `earl calibrate`
- `observer_face`: the synthetic face driven by the scripted observer (end-to-end mode)
- `evaluation`: accuracy on rendered faces (bench and tests)
"""
