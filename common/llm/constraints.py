"""Regex and choice constraints for local ``generate()``: a logits processor over a token trie.

At each step only tokens whose text keeps the output a prefix of some string the regex matches
are allowed (the ``regex`` package's partial matching decides), and end-of-text only once the
whole output matches. Walking a character trie of the vocabulary prunes every branch at its first
impossible character, so a step costs a few hundred regex checks, not one per vocabulary entry.
A ``choice`` list is the regex of its escaped alternatives.

Limits (documented in docs/architecture.md): a token whose text is an incomplete UTF-8 sequence is
never allowed under a constraint (so constrained output is built from whole characters), and JSON
Schema constraints are refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import regex
import torch
from transformers import LogitsProcessor, PreTrainedTokenizerBase

from common.llm.base import Constraint, LLMRequestError


def constraint_pattern(constraint: Constraint) -> regex.Pattern:
    """The compiled whole-output pattern for a regex or choice constraint."""
    if constraint.json_schema is not None:
        raise LLMRequestError(
            "the transformers backend supports regex and choice constraints, not json_schema; "
            "use the vllm or openai backend for JSON Schema"
        )
    source = (
        constraint.regex
        if constraint.regex is not None
        else "(?:" + "|".join(regex.escape(c) for c in constraint.choice or []) + ")"
    )
    try:
        return regex.compile(source)
    except regex.error as exc:
        raise LLMRequestError(f"invalid constraint regex {source!r}: {exc}") from exc


@dataclass
class _Node:
    token_ids: list[int] = field(default_factory=list)
    children: dict[str, _Node] = field(default_factory=dict)


class TokenTrie:
    """The vocabulary as a character trie of each token's text (built once per tokenizer)."""

    def __init__(self, tokenizer: PreTrainedTokenizerBase, vocab_size: int) -> None:
        self.root = _Node()
        special = set(tokenizer.all_special_ids)
        ids = [i for i in range(min(vocab_size, len(tokenizer))) if i not in special]
        for token_id, text in zip(ids, token_texts(tokenizer, ids), strict=True):
            if not text or "\ufffd" in text:
                continue
            node = self.root
            for ch in text:
                node = node.children.setdefault(ch, _Node())
            node.token_ids.append(token_id)

    def allowed(self, pattern: regex.Pattern, prefix: str) -> list[int]:
        """Token ids whose text keeps ``prefix + text`` a possible prefix of a match."""
        allowed: list[int] = []
        stack: list[tuple[_Node, str]] = [(self.root, prefix)]
        while stack:
            node, text = stack.pop()
            for ch, child in node.children.items():
                candidate = text + ch
                if pattern.fullmatch(candidate, partial=True):
                    allowed.extend(child.token_ids)
                    stack.append((child, candidate))
        return allowed


def token_texts(tokenizer: PreTrainedTokenizerBase, ids: list[int]) -> list[str]:
    """Each token's text as it reads mid-sentence.

    Decoding a token alone drops a SentencePiece word-start space, so each is decoded after an
    anchor token and the anchor's own text is removed.
    """
    anchor = tokenizer.encode("a", add_special_tokens=False)[:1]
    anchor_text = decode(tokenizer, anchor)
    texts = tokenizer.batch_decode(
        [[*anchor, i] for i in ids], skip_special_tokens=False, clean_up_tokenization_spaces=False
    )
    return [t[len(anchor_text) :] if t.startswith(anchor_text) else "\ufffd" for t in texts]


def decode(tokenizer: PreTrainedTokenizerBase, ids: list[int]) -> str:
    return tokenizer.decode(ids, skip_special_tokens=True, clean_up_tokenization_spaces=False)


class RegexLogitsProcessor(LogitsProcessor):
    """Masks every token that would break the pattern; stateless apart from a per-call cache."""

    def __init__(
        self,
        trie: TokenTrie,
        pattern: regex.Pattern,
        tokenizer: PreTrainedTokenizerBase,
        prompt_len: int,
        end_ids: list[int],
    ) -> None:
        self.trie = trie
        self.pattern = pattern
        self.tokenizer = tokenizer
        self.prompt_len = prompt_len
        self.end_ids = end_ids
        self._cache: dict[str, list[int]] = {}

    def _allowed(self, text: str) -> list[int]:
        if text not in self._cache:
            ids = self.trie.allowed(self.pattern, text)
            # end of text only once the output is complete; also the escape from a dead end, so a
            # row never has every logit at -inf (the output then fails the pattern visibly)
            if self.pattern.fullmatch(text) or not ids:
                ids = [*ids, *self.end_ids]
            self._cache[text] = ids
        return self._cache[text]

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        mask = torch.full_like(scores, float("-inf"))
        for row, ids in enumerate(input_ids.tolist()):
            generated = ids[self.prompt_len :]
            if any(t in self.end_ids for t in generated):
                allowed = self.end_ids  # a finished row only pads
            else:
                allowed = self._allowed(decode(self.tokenizer, generated))
            mask[row, allowed] = 0.0
        return scores + mask
