"""SeCBAD-RTC-v0, the bandwidth-control task: packet-level link model, traces, GCC baseline."""

from envs.rtc.env import OBSERVATION_NAMES, RTCEnv
from envs.rtc.traces import LinkTrace, load_alphartc_trace, load_mahimahi_trace, load_trace

__all__ = ["OBSERVATION_NAMES", "LinkTrace", "RTCEnv", "load_alphartc_trace", "load_mahimahi_trace", "load_trace"]
