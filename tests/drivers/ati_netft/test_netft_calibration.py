"""Counts per unit from netftapi2.xml, unit conversion, and the refusal to guess."""

from __future__ import annotations

import asyncio

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from drivers.ati_netft.calibration import (
    LBF_N,
    Calibration,
    fetch_calibration,
    parse_netftapi2,
    resolve_calibration,
    set_rdt_rate,
)
from drivers.ati_netft.errors import CalibrationError
from sim_backend.devices.netft import EmulatedNetFT, NetFTEmulatorConfig
from sim_backend.experiments.launch import free_port


def xml(cpf: str = "1000000", cpt: str = "1000000", fu: str = "N", tu: str = "Nm", extra: str = "") -> str:
    return (
        f"<?xml version='1.0'?><netft><runstat>0x00000000</runstat><cfgcpf>{cpf}</cfgcpf><cfgcpt>{cpt}</cfgcpt>"
        f"<scfgfu>{fu}</scfgfu><scfgtu>{tu}</scfgtu><comrdtrate>100</comrdtrate><comrdtbsiz>1</comrdtbsiz>{extra}</netft>"
    )


def test_n_and_nm_box_gives_one_over_counts() -> None:
    cal = parse_netftapi2(xml())
    assert cal.scales() == pytest.approx((1e-6,) * 6)
    assert (cal.rdt_rate_hz, cal.rdt_buffer_size) == (100, 1)


def test_other_units_are_converted_to_n_and_nm() -> None:
    cal = parse_netftapi2(xml(cpf="1000", cpt="1000", fu="lbf", tu="lbf-in"))
    assert cal.force_scale == pytest.approx(LBF_N / 1000)
    assert cal.torque_scale == pytest.approx(LBF_N * 0.0254 / 1000)
    mm = parse_netftapi2(xml(cpf="1000000", cpt="1000", fu="N", tu="Nmm"))
    assert mm.torque_scale == pytest.approx(1e-6)  # the same physical scale as cpt 1e6 in N·m


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("not xml", "not valid XML"),
        ("<netft><cfgcpt>1</cfgcpt><scfgfu>N</scfgfu><scfgtu>Nm</scfgtu></netft>", "cfgcpf"),
        (xml(cpf="abc"), "malformed"),
        (xml(fu="furlong"), "unknown force unit"),
        (xml(cpt="0"), "positive"),
        (xml().replace(">100<", ">0<"), "comrdtrate> 0; the box streams at 1–7000"),
        (xml().replace(">100<", ">70000<"), "comrdtrate> 70000"),
        (xml().replace("<comrdtbsiz>1<", "<comrdtbsiz>41<"), "comrdtbsiz> 41; the RDT buffer holds 1–40"),
        (xml().replace("<comrdtbsiz>1<", "<comrdtbsiz>-1<"), "comrdtbsiz> -1"),
    ],
)
def test_bad_or_incomplete_xml_is_refused_saying_what(text: str, message: str) -> None:
    with pytest.raises(CalibrationError, match=message):
        parse_netftapi2(text)


def test_without_http_and_without_override_the_driver_refuses_to_start() -> None:
    async def run() -> None:
        async with EmulatedNetFT(NetFTEmulatorConfig(port=0, http_port=None)) as box:
            with pytest.raises(CalibrationError, match="counts_per_force"):
                await asyncio.to_thread(resolve_calibration, "127.0.0.1", free_port(), None, 0.5)
            override = Calibration(1e6, 1e6)
            assert await asyncio.to_thread(resolve_calibration, "127.0.0.1", 1, override) is override
            assert box.streaming is False

    asyncio.run(run())
    with pytest.raises(CalibrationError, match="no sensor host"):
        resolve_calibration(None)


def test_calibration_is_read_and_the_rate_set_over_the_emulators_http() -> None:
    async def run() -> None:
        cfg = NetFTEmulatorConfig(port=0, http_port=0, counts_per_force=1000, counts_per_torque=1000, torque_unit="Nmm")
        async with EmulatedNetFT(cfg) as box:
            cal = await asyncio.to_thread(fetch_calibration, "127.0.0.1", box.http_port)
            assert cal.torque_scale == pytest.approx(1e-6) and cal.source.endswith("/netftapi2.xml")
            await asyncio.to_thread(set_rdt_rate, "127.0.0.1", 250, box.http_port)
            assert box.config.rate_hz == 250
            with pytest.raises(ValueError, match="1–7000"):
                set_rdt_rate("127.0.0.1", 9000, box.http_port)

    asyncio.run(run())


@settings(max_examples=300, deadline=None)
@given(st.text(max_size=400))
def test_fuzzed_xml_parses_or_raises_only_calibration_error(text: str) -> None:
    try:
        parse_netftapi2(text)
    except CalibrationError:
        pass
