"""Reader section of a scenario: the simulated EPC Gen2 UHF RFID reader's settings.

All values SI (s, Hz, m) or dB/dBm/dBi/dBic as the names say. Defaults model a
typical ETSI fixed reader at one channel near 866 MHz with four tilted circularly
polarised patches, as in "Trajectory Planning of a Moving Robot Empowers 3D
Localization of RFID Tags with a Single Antenna" (Section IV).
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

#: ETSI EN 302 208 high-power channel centres [Hz] (4-channel plan).
ETSI_CHANNELS_HZ: tuple[float, ...] = (865.7e6, 866.3e6, 866.9e6, 867.5e6)
#: FCC part 15.247 plan: 50 channels of 500 kHz from 902.75 MHz [Hz].
FCC_CHANNELS_HZ: tuple[float, ...] = tuple(902.75e6 + 0.5e6 * k for k in range(50))

_FROZEN = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)  # finite floats


class AntennaConfig(BaseModel):
    """Circularly polarised patch: cos^q power pattern fitted to the half-power beamwidth."""

    model_config = _FROZEN

    #: Peak gain of a compact UHF patch [dBic].
    gain_dbic: float = Field(6.0, ge=-10.0, le=20.0)
    hpbw_deg: float = Field(70.0, gt=10.0, lt=170.0)
    front_to_back_db: float = Field(20.0, ge=0.0, le=60.0)
    handedness: Literal["rhcp", "lhcp"] = "rhcp"
    axial_ratio_db: float = Field(1.0, ge=0.0, le=40.0)
    #: Cable, connector and port-multiplexer loss between reader and patch [dB]; with the
    #: defaults 30 dBm - 3 dB + 6 dBic = 33 dBm EIRP, inside ETSI's 2 W ERP (35.1 dBm EIRP).
    cable_loss_db: float = Field(3.0, ge=0.0, le=20.0)
    #: Phase-centre variation with the direction off boresight [m]: the E- and H-plane
    #: phase centres of a patch differ, so the one-way phase is k·Δ·sin²θ·cos 2φ (θ off
    #: boresight, φ from the patch's reference axis) beyond what a point phase centre gives.
    phase_astigmatism_m: float = Field(0.0, ge=-0.2, le=0.2)


class TagConfig(BaseModel):
    """Passive tag: half-wave dipole pattern, forward-link power-up threshold."""

    model_config = _FROZEN

    #: Read (power-up) sensitivity of a current tag IC on a real label [dBm].
    sensitivity_dbm: float = Field(-18.0, ge=-40.0, le=0.0)
    #: Peak gain; the pattern is the half-wave dipole's. 0 dBi: a compact (meandered) tag
    #: antenna is a little less efficient than an ideal half-wave dipole (2.15 dBi).
    gain_dbi: float = Field(0.0, ge=-20.0, le=6.0)
    #: Backscatter (modulation) efficiency of the reverse link [dB, ≤ 0].
    backscatter_loss_db: float = Field(-6.0, ge=-30.0, le=0.0)


class Gen2Config(BaseModel):
    """EPC Gen2 link and inventory parameters (times from the spec's formulas)."""

    model_config = _FROZEN

    tari_s: float = Field(25e-6, ge=6.25e-6, le=25e-6)
    #: Length of a data-1 symbol in units of Tari (spec: 1.5 .. 2).
    data1_tari: float = Field(2.0, ge=1.5, le=2.0)
    blf_hz: float = Field(256e3, ge=40e3, le=640e3)
    #: Divide ratio DR (8 or 64/3); TRcal = DR / BLF.
    divide_ratio: Literal["8", "64/3"] = "64/3"
    miller_m: Literal[1, 2, 4, 8] = 4
    pilot_tone: bool = True
    q_initial: int = Field(4, ge=0, le=15)
    q_c: float = Field(0.3, ge=0.1, le=0.5)
    #: "dynamic": the spec's Q-algorithm (Qfp moves by q_c per empty / collided slot, a
    #: QueryAdjust when round(Qfp) changes); "fixed": Q = q_initial in every round (plain
    #: framed slotted ALOHA of 2^Q slots).
    q_strategy: Literal["dynamic", "fixed"] = "dynamic"
    #: Inventoried-flag session. S0: the flag falls back to A as soon as the tag is
    #: unpowered; S1: it falls back s1_persistence_s after it was set, powered or not; S2, S3:
    #: it holds while the tag is powered and falls back once the tag has been unpowered for
    #: longer than s23_persistence_s.
    session: Literal["S0", "S1", "S2", "S3"] = "S0"
    #: "A": only tags in state A reply (each tag once per flag lifetime); "AB": dual target.
    target: Literal["A", "AB"] = "AB"
    #: S1 inventoried-flag persistence [s] (spec: 0.5 .. 5 s).
    s1_persistence_s: float = Field(2.0, ge=0.5, le=5.0)
    #: S2/S3 persistence of the flag while the tag is unpowered [s] (spec: more than 2 s).
    s23_persistence_s: float = Field(5.0, gt=2.0, le=3600.0)
    #: T2 in units of Tpri (spec: 3 .. 20).
    t2_tpri: float = Field(5.0, ge=3.0, le=20.0)
    #: T3 extra wait after T1 before an empty slot is declared, in Tpri.
    t3_tpri: float = Field(2.0, ge=0.0, le=100.0)
    epc_bits: int = Field(96, ge=16, le=496)

    @property
    def rtcal_s(self) -> float:
        """RTcal = data-0 + data-1 [s]."""
        return self.tari_s * (1.0 + self.data1_tari)

    @property
    def trcal_s(self) -> float:
        """TRcal = DR / BLF [s]."""
        dr = 8.0 if self.divide_ratio == "8" else 64.0 / 3.0
        return dr / self.blf_hz

    @model_validator(mode="after")
    def _check_trcal(self) -> Gen2Config:
        r, t = self.rtcal_s, self.trcal_s
        if not (1.1 * r - 1e-12 <= t <= 3.0 * r + 1e-12):
            raise ValueError(
                f"TRcal={t * 1e6:.1f} us (DR/BLF) must lie in [1.1, 3] x RTcal={r * 1e6:.1f} us; "
                "change blf_hz, divide_ratio or tari_s"
            )
        return self


class DeadAntennaWindow(BaseModel):
    """Antenna port `antenna` transmits nothing during [start_s, end_s)."""

    model_config = _FROZEN

    antenna: str = Field(min_length=1)
    start_s: float = Field(ge=0.0)
    end_s: float = Field(gt=0.0)

    @model_validator(mode="after")
    def _check_order(self) -> DeadAntennaWindow:
        if self.end_s <= self.start_s:
            raise ValueError(f"dead window end_s={self.end_s} must exceed start_s={self.start_s}")
        return self


class ReaderFaults(BaseModel):
    """Reader faults. A scenario may give them here or in its `faults` section, not in both
    (`scenarios.reader_faults`: one rule for every command and the env)."""

    model_config = _FROZEN

    #: Probability that a singulated read is lost (CRC error, host drop) [0, 1).
    read_loss_prob: float = Field(0.0, ge=0.0, lt=1.0)
    dead_antennas: tuple[DeadAntennaWindow, ...] = ()


class ChannelConfig(BaseModel):
    """Ray model knobs."""

    model_config = _FROZEN

    reflections: bool = True
    #: Faces smaller than this [m^2] are not used as specular reflectors.
    min_reflector_area_m2: float = Field(0.04, ge=0.0)
    #: At most this many faces (largest solid angle seen from the antenna) are tried as
    #: reflectors at each evaluation.
    max_reflectors: int = Field(32, ge=0, le=10000)
    #: At most this many specular paths per tag and antenna position (shortest first).
    max_reflections_per_tag: int = Field(4, ge=0, le=1000)
    #: Tags whose LOS loses more than this through occluders (a metal shadow: ∞) get no
    #: specular paths either [dB].
    shadow_db: float = Field(20.0, ge=0.0)
    #: Intersections closer than this to a path's end points are ignored [m]
    #: (a tag glued to a box is not blocked by its own box).
    endpoint_clearance_m: float = Field(0.02, ge=0.0, le=0.5)
    #: The antenna pose is checked every this much time [s] (and at every antenna switch);
    #: the open paths (blocking, candidate reflections) are recomputed when the antenna has
    #: moved more than visibility_step_m or turned more than visibility_step_deg since they
    #: were last computed for that port and channel. Path lengths, patterns, reflection
    #: points and polarisation are exact at every read time.
    visibility_update_s: float = Field(0.1, gt=0.0, le=5.0)
    visibility_step_m: float = Field(0.3, ge=0.0, le=2.0)
    visibility_step_deg: float = Field(10.0, ge=0.0, le=90.0)
    #: The powered set (coherent forward power on the open paths, exact geometry) is
    #: recomputed when the antenna moved more than this (≈ λ/7) or turned more than
    #: power_step_deg since its last evaluation for that port and channel.
    power_step_m: float = Field(0.05, ge=0.0, le=1.0)
    power_step_deg: float = Field(3.0, ge=0.0, le=90.0)
    #: Extra margin [dB] over the free-space bound when culling tags that cannot be powered.
    cull_margin_db: float = Field(6.0, ge=0.0, le=40.0)
    #: Number of random point scatterers (diffuse clutter), 0 = none.
    diffuse_scatterers: int = Field(0, ge=0, le=10000)
    #: More of them by volume [1/m^3] of the scene's box (floor to `scatterer_height_m`): the
    #: chairs, instruments, monitors, cables and people that the scene's boxes leave out.
    #: 0.2 /m³ (35 in the 9 m × 7 m lab) of 0.3 m² each (a chair or an instrument at UHF),
    #: from the four real datasets (`testbed fidelity`, docs/fidelity.md: 0.05/0.1/0.2/0.3
    #: measured): residual rms, longest gaps and per-antenna errors move toward the real
    #: ones on all four; the lab campaign's antenna 2 then leaves the paper's 35–55 cm.
    scatterer_density_m3: float = Field(0.2, ge=0.0, le=10.0)
    #: Radar cross-section of each diffuse scatterer [m^2].
    scatterer_rcs_m2: float = Field(0.3, gt=0.0, le=100.0)
    #: Diffuse scatterers lie between the floor and this height [m].
    scatterer_height_m: float = Field(2.5, gt=0.0, le=100.0)
    #: Tag-to-tag coupling: every other tag within this distance of a read tag re-radiates
    #: the field it receives into it (matched minimum-scattering tag antenna, σ = λ²G²/4π:
    #: Nikitin & Rao, IEEE AP Magazine 48(6), 2006; `sim.radio.channel.TagCoupling`) [m];
    #: 0 = off. A neighbour 10 cm away adds up to 0.28 of the direct amplitude. 1.0 m (the
    #: default; converged) moves the real replicas' joint errors and residuals toward the
    #: real ones on all four datasets; relock's "ours" carries the matching CI term
    #: (`CalibrationConfig.coupling_radius_m`), and the lab campaign's fused CI95 covers
    #: >= 95 % with both on (docs/fidelity.md, "The coupling term's dipole axes").
    tag_coupling_radius_m: float = Field(1.0, ge=0.0, le=2.0)


class PortConfig(BaseModel):
    """Settings of one antenna port, as a real reader sets them per port; a field left out
    (None) takes the reader's own (`tx_power_dbm`, `antenna.gain_dbic`, `antenna_dwell_s`)."""

    model_config = _FROZEN

    #: The antenna (a `robot.antennas` id) on this port.
    antenna: str = Field(min_length=1)
    tx_power_dbm: float | None = Field(None, ge=0.0, le=33.0)
    #: Peak gain of this port's patch [dBic] (same pattern as `antenna`'s otherwise).
    gain_dbic: float | None = Field(None, ge=-10.0, le=20.0)
    #: Time on this port before switching to the next one [s].
    dwell_s: float | None = Field(None, gt=0.0, le=60.0)


class ReaderConfig(BaseModel):
    """The simulated EPC Gen2 reader: radio, link, MAC, frequency plan, reports, faults."""

    model_config = _FROZEN

    tx_power_dbm: float = Field(30.0, ge=0.0, le=33.0)
    reader_sensitivity_dbm: float = Field(-84.0, ge=-110.0, le=-30.0)
    antenna: AntennaConfig = AntennaConfig()
    tag: TagConfig = TagConfig()
    gen2: Gen2Config = Gen2Config()
    channel: ChannelConfig = ChannelConfig()
    faults: ReaderFaults = ReaderFaults()

    region: Literal["etsi", "fcc"] = "etsi"
    #: ETSI: indices into ETSI_CHANNELS_HZ to use (cycled every hop_dwell_s); FCC: ignored.
    etsi_channels: tuple[int, ...] = (1,)
    #: Time on one channel before hopping [s] (FCC ≤ 0.4 s; ETSI ≤ 4 s).
    hop_dwell_s: float = Field(0.2, gt=0.0, le=4.0)
    #: Antenna ports in the multiplexing order (None: all the world's antennas in order).
    antenna_sequence: tuple[str, ...] | None = None
    #: Time spent on one antenna port before switching [s]; used only with `port_switch`
    #: "dwell" (a reader set to a fixed time per antenna).
    antenna_dwell_s: float = Field(0.25, gt=0.0, le=60.0)
    #: When the reader moves to the next port of `antenna_sequence`. "round_end" (default):
    #: at the end of each complete inventory round (the Query's frame run out, QueryAdjusts
    #: included), as a multi-port reader in its automatic modes does and as the real logs
    #: show (`benchmarks/real_port_timing.py`: a few ms per port visit, docs/fidelity.md):
    #: each port's visit lasts one round, its slots' durations summed (a port with no tag in
    #: its field: one round of empty slots), each port keeps its own dual target and Q
    #: between its visits, the carrier is off for each switch (S0 flags fall back to A), and
    #: the dwells are unused. "dwell": after the port's fixed dwell (`antenna_dwell_s`, or
    #: its `ports` entry's `dwell_s`), the round in progress cut short (the gymnasium ids
    #: v1 and v2 keep it; `sim.envs.EnvConfig.port_switch` sets it for an env).
    port_switch: Literal["dwell", "round_end"] = "round_end"
    #: Per-port settings (power, gain, dwell) of the ports they name; the others use the
    #: reader's own.
    ports: tuple[PortConfig, ...] = ()

    #: Reported phase noise standard deviation [rad] of a strong read (the reader's floor).
    #: With `rx_noise_floor_dbm` it gives the real logs' read-to-read noise (`testbed
    #: fidelity`: 0.015–0.019 rad on tracks under 1 m, 0.02–0.04 rad beyond, all datasets).
    phase_noise_std_rad: float = Field(0.013, ge=0.0, le=math.pi)
    #: Receiver noise floor [dBm]: a read at RSSI P has, on top of the floor, thermal phase
    #: noise of std 1/sqrt(2·SNR), SNR = P − this (None: the floor alone). −91 dBm: the
    #: real logs' noise growth with range; 7 dB below the −84 dBm read sensitivity.
    rx_noise_floor_dbm: float | None = Field(-91.0, ge=-130.0, le=-40.0)
    #: The reader's clock against the robot's pose clock [s]: reads are stamped this much
    #: late, plus a random per-read stamping jitter of std `timestamp_jitter_s`.
    clock_offset_s: float = Field(0.0, ge=-10.0, le=10.0)
    timestamp_jitter_s: float = Field(0.0, ge=0.0, le=1.0)
    phase_bits: int = Field(12, ge=1, le=24)
    #: Probability that a reported phase is off by π (reader's ambiguity).
    pi_flip_prob: float = Field(0.0, ge=0.0, le=1.0)
    rssi_noise_std_db: float = Field(0.5, ge=0.0, le=20.0)
    rssi_step_db: float = Field(0.5, ge=0.0, le=10.0)
    #: Random per-tag phase offset (uniform [0, 2π)) if True, else 0.
    tag_phase_offsets: bool = True
    #: Random per (antenna, channel) phase offset (uniform [0, 2π)) if True, else 0.
    antenna_phase_offsets: bool = True

    @model_validator(mode="after")
    def _check_plan(self) -> ReaderConfig:
        if not self.etsi_channels:
            raise ValueError("etsi_channels must name at least one channel index 0..3")
        bad = [c for c in self.etsi_channels if not 0 <= c < len(ETSI_CHANNELS_HZ)]
        if bad:
            raise ValueError(f"etsi_channels {bad} out of range; allowed indices 0..3")
        if self.region == "fcc" and self.hop_dwell_s > 0.4:
            raise ValueError(f"hop_dwell_s={self.hop_dwell_s} exceeds the FCC limit 0.4 s")
        if self.antenna_sequence is not None and not self.antenna_sequence:
            raise ValueError("antenna_sequence must be None or name at least one antenna")
        named = [p.antenna for p in self.ports]
        twice = sorted({a for a in named if named.count(a) > 1})
        if twice:
            raise ValueError(f"ports name antenna {twice[0]!r} more than once; one entry a port")
        return self

    def port(self, antenna: str) -> tuple[float, float, float]:
        """(tx power [dBm], peak gain [dBic], dwell [s]) of the port of `antenna`: its
        `ports` entry where it gives them, else the reader's own."""
        for p in self.ports:
            if p.antenna == antenna:
                return (self.tx_power_dbm if p.tx_power_dbm is None else p.tx_power_dbm,
                        self.antenna.gain_dbic if p.gain_dbic is None else p.gain_dbic,
                        self.antenna_dwell_s if p.dwell_s is None else p.dwell_s)
        return self.tx_power_dbm, self.antenna.gain_dbic, self.antenna_dwell_s

    @property
    def channels_hz(self) -> tuple[float, ...]:
        """Channel centre frequencies in hop order [Hz] (FCC order is shuffled by the reader)."""
        if self.region == "fcc":
            return FCC_CHANNELS_HZ
        return tuple(ETSI_CHANNELS_HZ[c] for c in self.etsi_channels)
