"""Expression recognition from 9 blue stickers or, without markers, 9 facial landmarks (docs/design.md section 5; docs/recognition.md).

- `face_geometry`: the 9-point face model, expression offsets, normalisation, built-in prototypes
- `synthetic`: the rendered sticker face (pose, light, blur, noise, hue, simulated users)
- `sources`: webcam, video file and synthetic frame sources behind one interface
- `grabber`: the capture thread that keeps only the newest frame and reopens lost sources
- `tracking`: HSV threshold, blobs, labelling, partial tracking, the fallback, the stickers' hue
- `landmarks`: the markerless tracker (dlib face detector + 68 landmarks; imported only when configured)
- `recognizer`: weighted distance to prototypes -> intensities
- `prototypes`, `calibration`, `calibrate_cli`: per-user calibration files, the wizard, `earl calibrate`
- `capture_quality`: the checks that refuse a bad calibration capture
- `offline`, `recognise_cli`: every frame of a recorded video (`earl recognise`, `calibrate --from-video`)
- `observer_face`: the synthetic face driven by the scripted observer (end-to-end mode)
- `evaluation`: accuracy on rendered faces (bench and tests)
- `photo_face`: a real photograph warped to happy / fear geometry (bench and tests of the landmarks tracker)
"""
