"""Reader section of a scenario (filled in by the reader work)."""

from pydantic import BaseModel, ConfigDict


class ReaderConfig(BaseModel):
    """Placeholder: the simulated EPC Gen2 reader's settings."""

    model_config = ConfigDict(frozen=True, extra="forbid")
