"""The RDT status word decoded into named flags, for the Net F/T (NETBA) and the Ethernet Axia.

Healthy is 0. On the Net F/T, 0x80010000 (summary + monitor condition latched: a threshold tripped)
is a warning, cleared with the RDT command 0x0041; any other non-zero word is an error.
"""

from __future__ import annotations

from enum import Enum, IntFlag


class NetFTStatus(IntFlag):
    """Net F/T status bits (bit 31 down to 1)."""

    HTTP_PROTOCOL_FAILURE = 1 << 1
    INTERNAL_TEMPERATURE = 1 << 2
    REFERENCE_VOLTAGE_OR_POWER_MONITOR = 1 << 3
    SERIAL_LINK_DATA_UNAVAILABLE = 1 << 4
    ANALOG_SUPPLY_TOO_LOW = 1 << 5
    ANALOG_SUPPLY_TOO_HIGH = 1 << 6
    ANALOG_GROUND_OUT_OF_RANGE = 1 << 7
    EXCITATION_CURRENT_LOW = 1 << 8
    EXCITATION_CURRENT_HIGH = 1 << 9
    ANALOG_BOARD_WATCHDOG = 1 << 10
    SERIAL_FLASH_SPI = 1 << 11
    SERIAL_EEPROM_I2C = 1 << 12
    STACK_CHECK = 1 << 13
    WATCHDOG_TIMEOUT = 1 << 14
    MONITOR_CONDITION_LATCHED = 1 << 16
    SATURATION_OR_AD_ERROR = 1 << 17
    DEVICENET_FAILURE = 1 << 18
    ETHERNET_IP_FAILURE = 1 << 19
    RDT_COMMUNICATION = 1 << 20
    CAN_COMMUNICATION = 1 << 21
    NETWORK_COMMUNICATION = 1 << 22
    CONFIG_INCOMPATIBLE_WITH_CALIBRATION = 1 << 23
    SETTINGS_VALIDATION = 1 << 24
    HALTED_CONFIGURATION_ERRORS = 1 << 25
    PROGRAM_MEMORY_VERIFICATION = 1 << 26
    SERIAL_LINK_COMMUNICATION = 1 << 27
    ANALOG_BOARD = 1 << 28
    DIGITAL_BOARD = 1 << 29
    CPU_OR_RAM = 1 << 30
    ERROR_SUMMARY = 1 << 31


class AxiaStatus(IntFlag):
    """Ethernet Axia status bits (manual Table 8.4)."""

    TEMPERATURE_OUT_OF_RANGE = 1 << 0
    SUPPLY_VOLTAGE_OUT_OF_RANGE = 1 << 1
    BROKEN_GAGE = 1 << 2
    BUSY = 1 << 3
    OTHER_ERROR = 1 << 5
    CALIBRATION_NOT_ACCESSIBLE = 1 << 7
    MONITOR_CONDITION_LATCHED = 1 << 16
    GAGE_OUT_OF_RANGE = 1 << 27
    SIMULATED_ERROR = 1 << 28
    CALIBRATION_CHECKSUM = 1 << 29
    FT_OUT_OF_RANGE = 1 << 30
    ANY_ERROR = 1 << 31


class Severity(str, Enum):
    OK = "ok"
    WARNING = "warning"
    ERROR = "error"


MONITOR_LATCH_WARNING = 0x8001_0000


def status_flags(word: int, product: str = "netft") -> list[str]:
    """Names of the bits set in ``word`` (``product`` is ``"netft"`` or ``"axia"``); unknown bits
    are reported as ``bit<N>``."""
    table = {"netft": NetFTStatus, "axia": AxiaStatus}.get(product)
    if table is None:
        raise ValueError(f"unknown product {product!r}; use 'netft' or 'axia'")
    names = []
    for bit in range(32):
        if word >> bit & 1:
            try:
                names.append(table(1 << bit).name or f"bit{bit}")
            except ValueError:
                names.append(f"bit{bit}")
    return names


def severity(word: int) -> Severity:
    """OK for 0, WARNING for a latched monitor condition only, ERROR otherwise."""
    if word == 0:
        return Severity.OK
    if word == MONITOR_LATCH_WARNING:
        return Severity.WARNING
    return Severity.ERROR
