"""What each shipped population gives the learner: how often its face is read as non-neutral, how often a
judgement is read on its own step, and how many non-neutral readings match neither that step's judgement
nor the one before (docs/experiments.md, "Which channels survive realistic participants").

    .venv/bin/python bench/participants_readings.py

Judgements: 1,200 paced steps drawn i.i.d. (40% happy, 30% neutral, 30% fear: roughly the scripted
observer's mix in `e`), 30 participants of each population (seed 1), pace 1 s.
"""

import numpy as np

from rig.participants import VirtualParticipant, load_population

STEPS, PARTICIPANTS = 1200, 30


def main() -> None:
    judgements = np.random.default_rng(0).choice([1, 0, -1], p=[0.4, 0.3, 0.3], size=STEPS)
    previous = np.r_[0, judgements[:-1]]
    for name in ("ideal", "typical", "tired", "inattentive"):
        population = load_population(name)
        rows = []
        for k in range(PARTICIPANTS):
            person = VirtualParticipant(population.participant(k, seed=1))
            read = np.array([person.dominant(int(j)) for j in judgements])
            shown = read != 0
            right = shown & ((read == judgements) | (read == previous))
            rows.append(
                (
                    shown.mean(),
                    (read == judgements)[judgements != 0].mean(),
                    (shown & ~right).sum() / max(shown.sum(), 1),
                    shown[:300].mean(),
                    shown[-300:].mean(),
                )
            )
        m = np.mean(rows, axis=0)
        print(
            f"{name:12s} non-neutral readings {m[0]:.2f} | judgements read on their own step {m[1]:.2f} | "
            f"non-neutral readings matching neither this nor the previous judgement {m[2]:.2f} | "
            f"non-neutral in minutes 0-5 {m[3]:.2f}, 15-20 {m[4]:.2f}"
        )


if __name__ == "__main__":
    main()
