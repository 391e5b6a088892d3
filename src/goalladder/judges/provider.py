"""What the three provider judges share: identity, and one request parsed into an Answer."""

from __future__ import annotations

from abc import ABC, abstractmethod

from goalladder.judges.base import Answer, Query
from goalladder.judges.config import ProviderSettings
from goalladder.judges.parse import ProviderReply, call_and_parse


class ProviderJudge(ABC):
    """A VLM behind an official SDK. Subclasses send one request and say how to probe."""

    settings: ProviderSettings

    @property
    def name(self) -> str:
        return self.settings.judge_name

    @property
    def cache_identity(self) -> str:
        return self.settings.cache_identity

    def judge(self, query: Query) -> Answer:
        return call_and_parse(lambda: self._request(query), self.settings.price_usd_per_mtok)

    @abstractmethod
    def _request(self, query: Query) -> ProviderReply:
        """One provider call; raises ProviderFailure on a transport or API error."""

    @abstractmethod
    def probe(self) -> None:
        """A cheap call that fails like a query would (key, URL, model)."""

    @abstractmethod
    def close(self) -> None: ...
