"""Emotion-model throughput: model steps per second, and the whole per-message path of the emotion
process without the network (decode agent/step JSON -> Transition -> model.step -> encode emotion/state).

    .venv/bin/python bench/emotion.py [--steps 200000] [--models rolls tdrl]

Transitions are random but fixed by --seed, drawn like a learner's: small TD errors, values in [0, 10],
the occasional food or social reward.
"""

from __future__ import annotations

import argparse
import random
import time

from rig.emotion import Transition, create_model, known_models
from rig.messages import AgentStep, decode, encode


def random_steps(count: int, seed: int) -> list[AgentStep]:
    rng = random.Random(seed)
    steps = []
    for n in range(count):
        value, next_value = rng.uniform(0, 10), rng.uniform(0, 10)
        food = rng.random() < 0.002
        social = rng.choice((-2.0, 0.0, 2.0)) if rng.random() < 0.05 else 0.0
        reward = (10.0 if food else 0.0) + social
        steps.append(
            AgentStep(
                session="bench",
                setting="a",
                run=0,
                trial=1 + n // 1000,
                step=1 + n % 1000,
                x=0.0,
                y=0.0,
                heading=8,
                cell=(0, 0),
                action=0,
                env_reward=10.0 if food else 0.0,
                social_reward=social,
                value=value,
                next_value=next_value,
                td_error=reward + 0.99 * next_value - value,
                preferences=[0.0] * 5,
                in_social_cell=social != 0.0,
                paced=False,
                done=food,
            )
        )
    return steps


def rate(count: int, seconds: float) -> str:
    return f"{count / seconds:12,.0f} steps/s  ({seconds / count * 1e6:6.2f} us/step)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=200_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--models", nargs="*", default=known_models())
    args = parser.parse_args()

    steps = random_steps(args.steps, args.seed)
    transitions = [Transition.from_step(s) for s in steps]
    payloads = [encode(s) for s in steps]
    print(f"{args.steps} transitions, seed {args.seed}")
    start = time.perf_counter()
    for payload in payloads:
        decode(payload, AgentStep)
    print(f"{'':>8} decode alone       {rate(len(payloads), time.perf_counter() - start)}")
    for name in args.models:
        model = create_model(name)
        start = time.perf_counter()
        for t in transitions:
            model.step(t)
        print(f"{name:>8} model.step        {rate(len(transitions), time.perf_counter() - start)}")

        model.reset()
        start = time.perf_counter()
        for payload in payloads:
            step = decode(payload, AgentStep)
            emotion = model.step(Transition.from_step(step))
            encode(emotion.to_message(name, run=step.run, trial=step.trial, step=step.step))
        print(f"{name:>8} decode+step+encode {rate(len(payloads), time.perf_counter() - start)}")


if __name__ == "__main__":
    main()
