"""Skill selection: encode the instruction, e = f_l(l), and pick k = argmax_k psi_k(e), where psi_k is
the cosine similarity to skill k's description (the paper's Algorithm 1, line 1).

The encoder is dependency-free and deterministic: content words plus character trigrams of each word,
hashed (blake2b, not Python's salted ``hash``) into a fixed-size vector, tf-idf weighted over the
library's descriptions, each part L2-normalised.
Selection refuses, with the scores, when the best match is too weak or not clearly the best.
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from schemas.errors import SelfVlaError

_WORD = re.compile(r"[a-z0-9]+")
_STOP_WORDS = frozenset(
    "a an and at by for from in into it its of off on onto or out the then to up with".split())


class SelectionError(SelfVlaError, ValueError):
    """Skill selection cannot run (an empty library, a bad configuration)."""


@dataclass(frozen=True)
class SelectionConfig:
    """Encoder size and refusal thresholds."""

    dimensions: int = 1024  # hashed vector size per feature kind (words, trigrams)
    word_weight: float = 0.6  # share of whole-word similarity in the score; trigrams get the rest
    min_score: float = 0.15  # below this best score the instruction matches no skill: refuse
    min_margin: float = 0.05  # best minus second-best score below this is ambiguous: refuse


@dataclass(frozen=True)
class Selection:
    """The outcome: ``skill`` (and its ``task``) or ``refused`` with a ``reason``; scores by skill."""

    skill: str | None
    task: str | None
    refused: bool
    reason: str
    scores: dict[str, float] = field(default_factory=dict)


def words(text: str) -> list[str]:
    """Lower-case content words of ``text`` (stop words removed)."""
    return [w for w in _WORD.findall(text.lower()) if w not in _STOP_WORDS]


def trigrams(text: str) -> list[str]:
    """Character trigrams of each content word, padded with '#' ("cpu" -> "#cp", "cpu", "pu#")."""
    grams: list[str] = []
    for word in words(text):
        padded = f"#{word}#"
        grams.extend(padded[i:i + 3] for i in range(len(padded) - 2))
    return grams


class TextEncoder:
    """f_l: text -> (2 * dimensions,) vector [word part, trigram part], each part tf-idf weighted and
    L2-normalised. The idf comes from the library's descriptions, so words every skill shares
    ("place", "tray") count less than the ones that tell skills apart ("cpu", "ram")."""

    def __init__(self, corpus: list[str], config: SelectionConfig = SelectionConfig()):
        self.config = config
        self._word_idf = _idf([_hashed(words(t), config.dimensions) for t in corpus])
        self._gram_idf = _idf([_hashed(trigrams(t), config.dimensions) for t in corpus])

    def __call__(self, text: str) -> np.ndarray:
        c = self.config
        word_part = _unit(_hashed(words(text), c.dimensions) * self._word_idf)
        gram_part = _unit(_hashed(trigrams(text), c.dimensions) * self._gram_idf)
        return np.concatenate([np.sqrt(c.word_weight) * word_part, np.sqrt(1.0 - c.word_weight) * gram_part])


def similarity(a: np.ndarray, b: np.ndarray) -> float:
    """Cosine similarity of two encodings (0 when either is empty)."""
    norm = float(np.linalg.norm(a) * np.linalg.norm(b))
    return 0.0 if norm == 0.0 else float(a @ b / norm)


class SkillSelector:
    """Selects a skill from the library's descriptions. ``skills`` maps name -> (description, task);
    :meth:`from_library` builds it from loaded ``Skill`` objects."""

    def __init__(self, skills: Mapping[str, tuple[str, str]], config: SelectionConfig = SelectionConfig()):
        if not skills:
            raise SelectionError("no skills to select from")
        if not 0.0 < config.word_weight < 1.0 or config.dimensions < 16:
            raise SelectionError(f"bad selection config {config}")
        self.config = config
        self._tasks = {name: task for name, (_, task) in skills.items()}
        self.encode = TextEncoder([desc for desc, _ in skills.values()], config)
        self._codes = {name: self.encode(desc) for name, (desc, _) in skills.items()}

    @classmethod
    def from_library(cls, library: Mapping[str, object], config: SelectionConfig = SelectionConfig()) -> SkillSelector:
        return cls({name: (s.description, s.task) for name, s in library.items()}, config)

    def scores(self, instruction: str) -> dict[str, float]:
        """psi_k(e) for every skill k."""
        e = self.encode(instruction)
        return {name: similarity(e, code) for name, code in self._codes.items()}

    def select(self, instruction: str) -> Selection:
        """argmax_k psi_k(e), or a refusal when the best score is weak or not clearly the best."""
        scores = self.scores(instruction)
        ranked = sorted(scores, key=scores.get, reverse=True)
        best = ranked[0]
        second = scores[ranked[1]] if len(ranked) > 1 else 0.0
        if scores[best] < self.config.min_score:
            return _refuse(f"no skill matches {instruction!r} (best {best!r} scores "
                           f"{scores[best]:.2f} < {self.config.min_score:.2f})", scores)
        if scores[best] - second < self.config.min_margin:
            return _refuse(f"{instruction!r} is ambiguous between {best!r} and {ranked[1]!r}", scores)
        return Selection(best, self._tasks[best], False, f"{best!r} scores {scores[best]:.2f}", scores)


def _refuse(reason: str, scores: dict[str, float]) -> Selection:
    return Selection(None, None, True, reason, scores)


def _hashed(features: list[str], dimensions: int) -> np.ndarray:
    vector = np.zeros(dimensions)
    for feature in features:
        digest = hashlib.blake2b(feature.encode(), digest_size=8).digest()
        vector[int.from_bytes(digest, "little") % dimensions] += 1.0
    return vector


def _idf(counts: list[np.ndarray]) -> np.ndarray:
    """Smoothed inverse document frequency per hashed feature: log((1 + n) / (1 + df)) + 1."""
    df = np.sum([c > 0 for c in counts], axis=0)
    return np.log((1.0 + len(counts)) / (1.0 + df)) + 1.0


def _unit(vector: np.ndarray) -> np.ndarray:
    norm = float(np.linalg.norm(vector))
    return vector if norm == 0.0 else vector / norm
