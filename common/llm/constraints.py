"""Regex and choice constraints for local ``generate()``: a logits processor that picks each token.

At each step the processor itself draws the next token from the model's distribution (with the
call's temperature) and accepts it if the output stays a prefix of some string the regex matches
(the ``regex`` package's partial matching decides; end-of-text only once the whole output
matches). A rejected token is removed and the draw repeated, which samples exactly from the
distribution restricted to the allowed tokens. After ``MAX_DRAWS`` rejections the allowed set is
computed outright by walking a character trie of the vocabulary, pruned at the first impossible
character. Then only the chosen token keeps a finite logit, so ``generate``'s own sampling takes it.
Loose stretches of a pattern (free reasoning) cost a regex check or two per token; tight ones (an
action with a closed set of ids) a walk over few trie branches. Greedy decoding takes the best
allowed token the same way. A ``choice`` list is the regex of its escaped alternatives.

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
        self.texts: list[str | None] = [None] * vocab_size  # None: never allowed under a constraint
        special = set(tokenizer.all_special_ids)
        ids = [i for i in range(min(vocab_size, len(tokenizer))) if i not in special]
        for token_id, text in zip(ids, token_texts(tokenizer, ids), strict=True):
            if not text or "\ufffd" in text:
                continue
            self.texts[token_id] = text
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


MAX_DRAWS = 8  # rejected draws before the allowed set is computed outright


class RegexLogitsProcessor(LogitsProcessor):
    """Chooses each row's next token under the pattern; one instance serves one ``generate`` call.

    ``generate`` applies custom processors before its temperature warper, so the processor applies
    ``temperature`` itself when it draws; draws use torch's global generator, which the backend
    seeds, so a seed still fixes the output.
    """

    def __init__(
        self,
        trie: TokenTrie,
        pattern: regex.Pattern,
        tokenizer: PreTrainedTokenizerBase,
        prompt_len: int,
        end_ids: list[int],
        temperature: float,
    ) -> None:
        self.trie = trie
        self.pattern = pattern
        self.tokenizer = tokenizer
        self.prompt_len = prompt_len
        self.end_ids = end_ids
        self.temperature = temperature
        self._allowed_sets: dict[str, list[int]] = {}

    def _allows(self, text: str, token: int) -> bool:
        if token in self.end_ids:
            return self.pattern.fullmatch(text) is not None
        piece = self.trie.texts[token] if token < len(self.trie.texts) else None
        return piece is not None and self.pattern.fullmatch(text + piece, partial=True) is not None

    def _allowed(self, text: str) -> list[int]:
        if text not in self._allowed_sets:
            ids = self.trie.allowed(self.pattern, text)
            # end of text once the output is complete; also the way out of a dead end, so a row
            # always has a token (the output then fails the pattern visibly)
            if self.pattern.fullmatch(text) or not ids:
                ids = [*ids, *self.end_ids]
            self._allowed_sets[text] = ids
        return self._allowed_sets[text]

    def _choose(self, text: str, scores: torch.Tensor) -> int:
        if self.temperature > 0:
            weights = torch.softmax(scores.float() / self.temperature, dim=-1)
            for _ in range(MAX_DRAWS):
                if float(weights.sum()) <= 0:
                    break
                token = int(torch.multinomial(weights, 1))
                if self._allows(text, token):
                    return token
                weights[token] = 0.0
            allowed = torch.tensor(self._allowed(text))
            restricted = torch.softmax(scores.float()[allowed] / self.temperature, dim=-1)
            return int(allowed[int(torch.multinomial(restricted, 1))])
        for token in torch.argsort(scores, descending=True)[:MAX_DRAWS].tolist():
            if self._allows(text, token):
                return token
        allowed = torch.tensor(self._allowed(text))
        return int(allowed[int(torch.argmax(scores[allowed]))])

    def __call__(self, input_ids: torch.LongTensor, scores: torch.FloatTensor) -> torch.FloatTensor:
        mask = torch.full_like(scores, float("-inf"))
        for row, ids in enumerate(input_ids.tolist()):
            generated = ids[self.prompt_len :]
            if any(t in self.end_ids for t in generated):
                mask[row, self.end_ids] = 0.0  # a finished row only pads
                continue
            mask[row, self._choose(decode(self.tokenizer, generated), scores[row])] = 0.0
        return scores + mask
