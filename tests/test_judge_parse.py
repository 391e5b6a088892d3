"""The answer parser on replies shaped like real VLM answers, and the prompt it parses for."""

import numpy as np
import pytest

from goalladder.judges.base import Verdict
from goalladder.judges.parse import parse_answer
from goalladder.judges.prompt import (
    ANSWER_SCHEMA,
    PROMPT_VERSION,
    build_prompt,
    decode_png,
    encode_frame_png,
)

F, S, N = Verdict.FIRST, Verdict.SECOND, Verdict.NO_DECISION

# (reply, verdict, error expected)
TABLE = [
    # JSON, as asked
    ('{"reasoning": "The pole in Image 2 is upright.", "answer": 2}', S, False),
    ('{"reasoning": "Image 1 is closer.", "answer": 1}', F, False),
    ('{"reasoning": "They look the same.", "answer": 0}', N, False),
    ('{"answer": "2", "reasoning": "string digit"}', S, False),
    ('{"reasoning": "x", "answer": "Image 1"}', F, False),
    ('{"Answer": 2}', S, False),
    ('{"reasoning": "x", "final_answer": 1}', F, False),
    # fenced, embedded, after prose; the last object wins
    ('```json\n{"reasoning": "drawer open in 2", "answer": 2}\n```', S, False),
    (
        "1. Image 1 shows a closed drawer.\n2. Image 2 shows it half open.\n"
        '3. Yes.\n4. Image 2.\n\n{"reasoning": "The drawer is more open in Image 2.", "answer": 2}',
        S,
        False,
    ),
    ('Example: {"answer": 1}. My reply: {"reasoning": "r", "answer": 2}', S, False),
    ('{"reasoning": "braces {inside} text", "answer": 1}', F, False),
    # JSON with an answer outside 0/1/2
    ('{"reasoning": "x", "answer": 3}', N, True),
    ('{"reasoning": "x", "answer": "maybe"}', N, True),
    ('{"reasoning": "x", "answer": true}', N, True),
    # labels
    ("Answer: 2", S, False),
    ("Final answer: Image 1", F, False),
    ("The answer is 2.", S, False),
    ("**Answer:** 1", F, False),
    ("answer = 0", N, False),
    ("After comparing both, answer: image 2", S, False),
    ("'answer': 2", S, False),
    # decisive phrases
    ("The goal is better achieved in Image 2.", S, False),
    ("Image 1 is better.", F, False),
    ("image 2 is closer to the goal", S, False),
    ("In image 1 the pole is closer to vertical.", F, False),
    ("I would choose image 2.", S, False),
    ("I prefer 1", F, False),
    ("Image 1 shows the pole tilted left. Image 2 shows the pole more upright.", S, False),
    ("The cart is the same in both, but Image 2 is better balanced.", S, False),
    ("Image 2 is not better than Image 1; the goal is better achieved in Image 1.", F, False),
    # last line or trailing digit
    ("The pole is more vertical in the second picture.\n2", S, False),
    ("Reasoning: the drawer is further open.\n**Image 2**", S, False),
    ("1", F, False),
    ("2\n", S, False),
    ("My choice: 2", S, False),
    ("The window is more open in the first frame. 1.", F, False),
    # no difference
    ("There is no difference between the two images.", N, False),
    ("Both images are identical in terms of the goal.", N, False),
    ("Neither image achieves the goal.", N, False),
    # refusals
    ("I can't help with comparing these images.", N, True),
    ("I cannot determine which image is better from these frames.", N, True),
    ("I'm unable to see the images.", N, True),
    ("It is impossible to tell.", N, True),
    # empty and garbage
    ("", N, True),
    ("   \n  ", N, True),
    ("lorem ipsum dolor sit amet", N, True),
    ("The images show a robot arm.", N, True),
    ("3", N, True),
    ("{not json at all", N, True),
    # echoing the prompt is not an answer
    ("What is shown in Image 1?", N, True),
]


@pytest.mark.parametrize(("reply", "verdict", "has_error"), TABLE)
def test_parse_table(reply: str, verdict: Verdict, has_error: bool) -> None:
    parsed = parse_answer(reply)
    assert parsed.verdict == verdict, (reply, parsed)
    assert (parsed.error is not None) == has_error, (reply, parsed)


def test_none_is_empty() -> None:
    assert parse_answer(None).error == "empty answer"


def test_json_reasoning_kept() -> None:
    parsed = parse_answer('{"reasoning": "pole upright", "answer": 2}')
    assert parsed.reasoning == "pole upright"
    assert parsed.rule == "json"


def test_prompt_follows_the_paper_template() -> None:
    prompt = build_prompt("is pole balanced upright")
    assert prompt.startswith("The goal is pole balanced upright.\n")
    for question in (
        "1. What is shown in Image 1?",
        "2. What is shown in Image 2?",
        "3. Is there any difference between Image 1 and Image 2 in terms of achieving the goal?",
        "4. Is the goal better achieved in Image 1 or in Image 2? Explain your reasoning.",
    ):
        assert question in prompt
    assert "If the goal is better achieved in Image 2 than it is in Image 1" in prompt
    assert '"answer"' in prompt
    # a trailing period in an instruction is not doubled
    assert build_prompt("of the robotic arm is to open the window.").startswith(
        "The goal of the robotic arm is to open the window.\n"
    )
    assert PROMPT_VERSION == "goalladder-v1"
    assert ANSWER_SCHEMA["required"] == ["reasoning", "answer"]


def test_png_upscales_small_frames_crisply() -> None:
    frame = np.zeros((64, 64, 3), np.uint8)
    frame[10, 20] = (255, 0, 0)
    pixels = decode_png(encode_frame_png(frame, min_image_size=256))
    assert pixels.shape == (256, 256, 3)
    assert (pixels[40:44, 80:84] == (255, 0, 0)).all()  # nearest neighbour, factor 4
    assert pixels[39, 80].tolist() == [0, 0, 0]
    big = np.full((300, 300, 3), 7, np.uint8)
    assert decode_png(encode_frame_png(big, min_image_size=256)).shape == (300, 300, 3)
    with pytest.raises(ValueError, match="frame"):
        encode_frame_png(np.zeros((4, 4), np.uint8))
