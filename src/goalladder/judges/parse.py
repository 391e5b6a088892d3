"""From a VLM's reply to a verdict, tolerantly.

Models asked for ``{"reasoning": ..., "answer": 1|2|0}`` answer in many shapes: the JSON
object (bare, in a ```json fence, or after prose), "Answer: 2", "Image 2 is better",
"**Image 1**" on the last line, a bare digit, a refusal, nothing at all. :func:`parse_answer`
reads them in that order of trust; whatever it cannot read is ``NO_DECISION`` with ``error``
set, so a parser that looks for the wrong token shows up as errors instead of silent "unsure".
Answer 1 is ``Verdict.FIRST``, 2 is ``Verdict.SECOND``, 0 ("no difference", "unsure") is
``NO_DECISION`` without an error: the model did answer.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass

from goalladder.judges.base import Answer, Verdict
from goalladder.judges.config import estimate_cost_usd
from goalladder.judges.errors import ProviderFailure

_ANSWER_KEYS = ("answer", "final_answer", "choice", "better_image", "verdict")

_VALUE_WORDS: dict[str, Verdict] = {
    "1": Verdict.FIRST,
    "image 1": Verdict.FIRST,
    "image1": Verdict.FIRST,
    "first": Verdict.FIRST,
    "2": Verdict.SECOND,
    "image 2": Verdict.SECOND,
    "image2": Verdict.SECOND,
    "second": Verdict.SECOND,
    "0": Verdict.NO_DECISION,
    "none": Verdict.NO_DECISION,
    "neither": Verdict.NO_DECISION,
    "equal": Verdict.NO_DECISION,
    "tie": Verdict.NO_DECISION,
    "same": Verdict.NO_DECISION,
    "unsure": Verdict.NO_DECISION,
    "no difference": Verdict.NO_DECISION,
}

_FILLER = r"(?:\*\*|[\s\"'`])*"
_ANSWER_LABEL = re.compile(
    r"\b(?:final\s+)?answer\b"
    + _FILLER
    + r"(?:is\b|[:=\-])?"
    + _FILLER
    + r"(?:image\s*)?([012])(?!\d)"
)
# Decisive phrases, most specific first; the last match in the text is the conclusion.
_DECISIVE = (
    re.compile(r"\b(?:better|best|more(?:\s+fully)?|most)\s+achieved\s+in\s+image\s*([12])\b"),
    re.compile(
        r"\bimage\s*([12])\b\s*(?:\w+\s+){0,3}?(?:better|closer|superior|preferred|wins|"
        r"more\s+(?:upright|balanced|vertical|open|closed|complete|advanced|successful))\b"
    ),
    re.compile(r"\b(?:prefer|choose|pick|select|go\s+with|favou?r)\s+(?:image\s*)?([12])\b"),
)
_NEGATION = re.compile(r"\bnot\b|n't\b|\bless\b")
_REFUSAL = re.compile(
    r"\b(?:i\s+(?:can(?:no|')t|cannot|am\s+unable|am\s+not\s+able|won't)|unable\s+to|"
    r"(?:cannot|can't|impossible\s+to)\s+(?:determine|tell|decide|compare|see|assess)|"
    r"not\s+possible\s+to|insufficient\s+information)"
)
_NO_DIFFERENCE = re.compile(
    r"\b(?:no\s+(?:\w+\s+)?difference|equally|neither|identical|the\s+same|unsure|not\s+sure)\b"
)
_LAST_LINE = re.compile(r"^(?:answer\s*[:=]?\s*)?(?:image\s*)?([012])$")
_TRAILING_DIGIT = re.compile(r"(?<!image )(?<!image)(?<![\w.])([012])[\s.)\]!*`\"']*$")


@dataclass(frozen=True)
class ParsedAnswer:
    verdict: Verdict
    error: str | None = None
    """None when the model gave a readable answer (0 included)."""
    rule: str = ""
    """Which rule read it: json, label, phrase, no-difference, last-line, refusal, ..."""
    reasoning: str | None = None


def parse_answer(text: str | None) -> ParsedAnswer:
    """The verdict a reply states; ``NO_DECISION`` with ``error`` set when unreadable."""
    if text is None or not text.strip():
        return ParsedAnswer(Verdict.NO_DECISION, error="empty answer", rule="empty")
    from_json = _parse_json(text)
    if from_json is not None:
        return from_json
    lowered = text.lower()
    label = _last_group(_ANSWER_LABEL, lowered)
    if label is not None:
        return _from_value(label, "label")
    decisive = _last_decisive(lowered)
    if decisive is not None:
        return _from_value(decisive, "phrase")
    if _REFUSAL.search(lowered):
        return ParsedAnswer(Verdict.NO_DECISION, error="refusal", rule="refusal")
    last_line = _strip_markup(lowered.strip().splitlines()[-1])
    match = _LAST_LINE.match(last_line) or _TRAILING_DIGIT.search(lowered.rstrip())
    if match is not None:
        return _from_value(match.group(1), "last-line")
    if _NO_DIFFERENCE.search(lowered):
        return ParsedAnswer(Verdict.NO_DECISION, rule="no-difference")
    return ParsedAnswer(Verdict.NO_DECISION, error="unparseable answer", rule="unparseable")


def _parse_json(text: str) -> ParsedAnswer | None:
    """The last JSON object in ``text`` that has an answer key (fenced, bare or embedded)."""
    decoder = json.JSONDecoder()
    found: dict[str, object] | None = None
    for start in (m.start() for m in re.finditer(r"\{", text)):
        try:
            value, _ = decoder.raw_decode(text, start)
        except ValueError:
            continue
        if isinstance(value, dict) and _answer_key(value) is not None:
            found = value
    if found is None:
        return None
    key = _answer_key(found)
    assert key is not None
    reasoning = found.get("reasoning")
    verdict = _value_verdict(found[key])
    if verdict is None:
        return ParsedAnswer(
            Verdict.NO_DECISION, error=f"invalid answer value {found[key]!r}", rule="json"
        )
    text_reasoning = reasoning if isinstance(reasoning, str) else None
    return ParsedAnswer(verdict, rule="json", reasoning=text_reasoning)


def _answer_key(obj: dict[str, object]) -> str | None:
    lowered = {key.lower(): key for key in obj}
    return next((lowered[k] for k in _ANSWER_KEYS if k in lowered), None)


def _value_verdict(value: object) -> Verdict | None:
    if isinstance(value, bool):
        return None
    if isinstance(value, int | float) and value in (0, 1, 2):
        return {0: Verdict.NO_DECISION, 1: Verdict.FIRST, 2: Verdict.SECOND}[int(value)]
    if isinstance(value, str):
        return _VALUE_WORDS.get(_strip_markup(value.lower()))
    return None


def _from_value(value: str, rule: str) -> ParsedAnswer:
    verdict = _VALUE_WORDS[value]
    return ParsedAnswer(verdict, rule=rule)


def _last_group(pattern: re.Pattern[str], text: str) -> str | None:
    matches = list(pattern.finditer(text))
    return matches[-1].group(1) if matches else None


def _last_decisive(text: str) -> str | None:
    best: tuple[int, str] | None = None
    for pattern in _DECISIVE:
        for match in pattern.finditer(text):
            if _NEGATION.search(match.group(0)):
                continue
            if best is None or match.start() > best[0]:
                best = (match.start(), match.group(1))
    return None if best is None else best[1]


def _strip_markup(text: str) -> str:
    return text.strip().strip("*_`#\"'.:!()[] ").strip()


@dataclass
class ProviderReply:
    """What a provider returned, before parsing."""

    text: str
    input_tokens: int = 0
    output_tokens: int = 0
    blocked: str | None = None
    """Why the provider returned no usable text (e.g. "SAFETY", "no candidates")."""


def reply_to_answer(reply: ProviderReply, *, latency_s: float, cost_usd: float) -> Answer:
    if reply.blocked is not None and not reply.text.strip():
        blocked = f"blocked: {reply.blocked}"
        parsed = ParsedAnswer(Verdict.NO_DECISION, error=blocked, rule="blocked")
    else:
        parsed = parse_answer(reply.text)
    return Answer(
        verdict=parsed.verdict,
        raw=reply.text,
        latency_s=latency_s,
        input_tokens=reply.input_tokens,
        output_tokens=reply.output_tokens,
        cost_usd=cost_usd,
        error=parsed.error,
        extra={"parsed_by": parsed.rule, "queries": 1},
    )


def call_and_parse(
    request: Callable[[], ProviderReply], price_usd_per_mtok: tuple[float, float] | None
) -> Answer:
    """Run one provider request and turn its reply, or its failure, into an Answer."""
    start = time.monotonic()
    try:
        reply = request()
    except ProviderFailure as failure:
        answer = failure.to_answer(latency_s=time.monotonic() - start)
        answer.extra["queries"] = 1
        return answer
    cost = estimate_cost_usd(price_usd_per_mtok, reply.input_tokens, reply.output_tokens)
    answer = reply_to_answer(reply, latency_s=time.monotonic() - start, cost_usd=cost)
    if price_usd_per_mtok is None:
        answer.extra["cost_note"] = "no price known for this model: cost counted as 0"
    return answer
