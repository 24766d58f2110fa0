"""Async HTTP client of the reward service (scores and rollback reflections)."""

from __future__ import annotations

from common.schemas import ReflectionRequest, ReflectionResponse, RewardRequest, RewardResponse
from services._client import ServiceClient


class RewardClient(ServiceClient):
    async def score(self, req: RewardRequest) -> RewardResponse:
        return await self._call("/v1/score", req, RewardResponse)

    async def score_batch(self, reqs: list[RewardRequest]) -> list[RewardResponse | Exception]:
        return await self._call_batch("/v1/score/batch", reqs, RewardResponse)

    async def reflect(self, req: ReflectionRequest) -> ReflectionResponse:
        return await self._call("/v1/reflect", req, ReflectionResponse)

    async def reflect_batch(self, reqs: list[ReflectionRequest]) -> list[ReflectionResponse | Exception]:
        return await self._call_batch("/v1/reflect/batch", reqs, ReflectionResponse)
