"""Studies with participants: a study file, assignment to conditions, consent, withdrawal, analysis across
people (docs/study.md).

A study keeps everything of its participants under its data directory (`study.data_dir`):

    <data_dir>/registry.json                  who is enrolled: pseudonymous id, slot, order, seed, state
    <data_dir>/audit.jsonl                    one line per event (enrolled, consent, withdrawn); no personal data
    <data_dir>/participants/<id>/consent.json the consent answers, written before anything is recorded
    <data_dir>/participants/<id>/calibration/ the participant's expression prototypes (camera.calibration_dir)
    <data_dir>/participants/<id>/sessions/<condition>/   rig.session_dir of that condition: ordinary
                                              session directories (rig.session), recordings inside them
    <data_dir>/participants/<id>/logs/        the rig's process logs of their runs
    <data_dir>/analysis/, <data_dir>/exports/ derived from all participants (deleted on a withdrawal)

Modules: `schema` (the study file), `assignment` (orders and slots), `consent`, `store` (registry,
paths, withdrawal), `runner` (a participant's visit on a real rig), `analysis`, `export`, `cli`.
"""
