"""Recording the bus into MCAP files, reading them back, replaying, exporting, and a live Foxglove bridge.

One session directory holds its recording as `recording-000.mcap`, `recording-001.mcap`, ... (a new part
each time the recorder starts while that session is on). Each bus key is one MCAP channel named by its
suffix (`agent/step`), with the key's JSON schema from `rig.messages`; `camera/preview` is stored as a
`foxglove.CompressedImage` JSON message so that Foxglove shows it. See docs/recording.md.
"""
