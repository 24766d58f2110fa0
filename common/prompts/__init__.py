"""The paper's prompts, versioned, with typed builders and the parsers of their replies.

Every text lives in :mod:`common.prompts.templates`; each template's ``version`` changes whenever
its text does, and ``PROMPT_VERSIONS`` maps template names to versions for responses to report.
"""

from common.prompts.compare import CompareParseError, compare_messages, parse_compare
from common.prompts.policy import policy_messages, policy_reply, trajectory_blocks
from common.prompts.reflection import (
    ReflectionParseError,
    extract_reflection,
    reflection_messages,
    rollback_reply,
)
from common.prompts.reward import RewardParseError, parse_reward, reward_messages
from common.prompts.template import Message, PromptTemplate, ReplyParseError
from common.prompts.templates import (
    COMPARE,
    DENSE_CAPTION,
    ELEMENT_FUNCTIONALITY,
    POLICY,
    PROMPT_VERSIONS,
    REFLECTION,
    REWARD,
    STATE_TRANSITION,
    TEMPLATES,
    WORLD_MODEL,
)
from common.prompts.textui import (
    caption_messages,
    element_functionality_messages,
    phrasings,
    state_transition_messages,
)
from common.prompts.world_model import (
    WORLD_MODEL_END,
    PageParseError,
    extract_predicted_page,
    extract_predicted_url,
    world_model_messages,
    world_model_reply,
)

__all__ = [
    "COMPARE",
    "DENSE_CAPTION",
    "ELEMENT_FUNCTIONALITY",
    "POLICY",
    "PROMPT_VERSIONS",
    "REFLECTION",
    "REWARD",
    "STATE_TRANSITION",
    "TEMPLATES",
    "WORLD_MODEL",
    "WORLD_MODEL_END",
    "CompareParseError",
    "Message",
    "PageParseError",
    "PromptTemplate",
    "ReflectionParseError",
    "ReplyParseError",
    "RewardParseError",
    "caption_messages",
    "compare_messages",
    "element_functionality_messages",
    "extract_predicted_page",
    "extract_predicted_url",
    "extract_reflection",
    "parse_compare",
    "parse_reward",
    "phrasings",
    "policy_messages",
    "policy_reply",
    "reflection_messages",
    "reward_messages",
    "rollback_reply",
    "state_transition_messages",
    "trajectory_blocks",
    "world_model_messages",
    "world_model_reply",
]
