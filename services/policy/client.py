"""Async HTTP client of the policy service."""

from __future__ import annotations

from common.schemas import PolicyRequest, PolicyResponse
from services._client import ServiceClient


class PolicyClient(ServiceClient):
    async def propose(self, req: PolicyRequest) -> PolicyResponse:
        return await self._call("/v1/propose", req, PolicyResponse)

    async def propose_batch(self, reqs: list[PolicyRequest]) -> list[PolicyResponse | Exception]:
        return await self._call_batch("/v1/propose/batch", reqs, PolicyResponse)
