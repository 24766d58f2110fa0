"""Build the agent a ``PolicySpec`` names, in whichever process plays the episodes."""

from __future__ import annotations

from common.llm import build_backend
from common.llm.scripted import ScriptedBackend
from common.settings import BackendSettings, Settings
from evaluation.agents import Agent, PolicyAgent, PolicyServiceAgent, evaluation_policy_settings
from evaluation.oracles import scripted_agent, suite_oracle
from evaluation.spec import PolicySpec


def build_agent(spec: PolicySpec, suite: str, settings: Settings) -> Agent:
    """The agent for ``spec``; a model is loaded here (seconds to minutes for a local checkpoint)."""
    match spec.kind:
        case "oracle":
            return suite_oracle(suite)
        case "scripted-agent":
            return scripted_agent(spec.name or "")
        case "service":
            return PolicyServiceAgent(
                spec.url or "", token=settings.policy.auth_token, timeout_s=settings.eval.policy_timeout_s
            )
        case "scripted":
            backend = ScriptedBackend.from_script(spec.script or "")
            return PolicyAgent(backend, evaluation_policy_settings(settings.policy), name=spec.label())
        case _:
            llm = BackendSettings(
                backend=spec.backend or "transformers",
                model=spec.model or spec.model_path or "policy",
                base_url=spec.base_url or BackendSettings().base_url,
                api_key=settings.policy.llm.api_key,
                model_path=spec.model_path,
                gguf_file=spec.gguf_file,
                adapter_path=spec.adapter_path,
                device=spec.device,
                max_tokens=spec.max_tokens,
            )
            policy_settings = evaluation_policy_settings(settings.policy).model_copy(
                update={"llm": llm, "constrain_actions": spec.constrain_actions}
            )
            return PolicyAgent(build_backend(llm), policy_settings, name=spec.label())
