"""Async HTTP client of the world-model service."""

from __future__ import annotations

from common.schemas import WorldModelRequest, WorldModelResponse
from services._client import ServiceClient


class WorldModelClient(ServiceClient):
    async def predict(self, req: WorldModelRequest) -> WorldModelResponse:
        return await self._call("/v1/predict", req, WorldModelResponse)

    async def predict_batch(self, reqs: list[WorldModelRequest]) -> list[WorldModelResponse | Exception]:
        return await self._call_batch("/v1/predict/batch", reqs, WorldModelResponse)
