"""Packet-level model of one RTC sender and one bottleneck link, compiled with numba.

The model (exact for a FIFO served at a constant rate between capacity changes):

- **Encoder.** Frame ``k`` is captured at ``k / fps`` seconds; its size is
  ``target / 8 / fps * factor_k`` bytes (``factor_k`` a positive noise factor of mean 1) and it is cut
  into ``ceil(size / packet_bytes)`` packets of equal size.
- **Pacer.** A FIFO that releases packets at ``pacing_factor * target``: a packet leaves the sender at
  ``send = max(capture time, previous send + previous size * 8 / (pacing_factor * target))``.
- **Link.** On arrival (at ``send``; the sender-to-bottleneck hop takes no time) a packet is lost with
  probability ``loss_prob``; otherwise it is dropped if the queue's backlog plus the packet exceeds
  ``queue_bytes`` (drop tail, the backlog including what is left of the packet in service). A
  work-conserving FIFO at ``capacity`` bytes/s has backlog ``capacity * (link_free - t)^+`` at time
  ``t``, where ``link_free`` is the departure time of the last accepted packet, so an accepted packet
  starts service at ``max(send, link_free)`` and departs ``size / capacity`` later. When the capacity
  changes at ``t0``, the remaining work of every packet not yet departed is served at the new rate:
  times after ``t0`` are rescaled by ``old / new`` around ``t0``.
- **Path.** A departed packet reaches the receiver ``prop`` seconds later (``prop = RTT / 2`` at its
  departure), in order: ``recv = max(depart + prop, previous recv + service time)``, so receptions
  never overlap (a shorter path after an RTT change bunches packets, it does not reorder them).
- **Receive rate.** The bytes of a packet arrive uniformly over its reception interval
  ``[recv - service time, recv]``; the bytes received in a window are the overlaps of those intervals
  with it, so the receive rate over any window never exceeds the capacity that served the bytes.

Why hand-written and compiled: a drop-tail queue is a sequential recursion (each drop decision depends
on the accepted packets before it), no maintained Python package simulates one at packet level, and a
Python loop over the ~100 packets of a 200 ms step would cost more than the learner's step. numba
compiles the loop once (cached on disk) and a step then costs microseconds.
"""

import math

import numpy as np
from numba import njit

# indices into the float state
LINK_FREE, PACER_FREE, LAST_RECV, CAPACITY, PROP = 0, 1, 2, 3, 4
FLOAT_STATE_SIZE = 5
# indices into the integer state
N_PENDING, N_INFLIGHT, NEXT_SEQ, NEXT_FRAME = 0, 1, 2, 3
INT_STATE_SIZE = 4
# indices into the statistics of one interval
(
    BYTES_SENT,
    PACKETS_SENT,
    PACKETS_DROPPED,
    PACKETS_LOST,
    BYTES_RECEIVED,
    PACKETS_RECEIVED,
    DELAY_SUM,
    OLDEST_INFLIGHT_SEND,
    FRAMES_USED,
    UNIFORMS_USED,
) = range(10)
STATS_SIZE = 10
# rows of the pending (in the pacer or released but not yet at the link) packet table
P_SEND, P_SIZE, P_SEQ = 0, 1, 2
# rows of the in-flight (accepted by the link, not yet received) packet table
F_SEND, F_SIZE, F_SEQ, F_START, F_DEPART, F_RECV = 0, 1, 2, 3, 4, 5
# rows of the delivered-packet feedback table
O_SEND, O_RECV, O_SIZE, O_SEQ = 0, 1, 2, 3


@njit(cache=True)
def _rescale_queue(t0, old_capacity, new_capacity, new_prop, fstate, istate, inflight):
    """Serve the remaining work of packets not yet departed at the new rate, re-route them with the
    new propagation delay."""
    ratio = old_capacity / new_capacity
    n = istate[N_INFLIGHT]
    previous_recv = fstate[LAST_RECV]
    for i in range(n):
        depart = inflight[F_DEPART, i]
        if depart <= t0:
            previous_recv = inflight[F_RECV, i]
            continue
        start = inflight[F_START, i]
        if start > t0:
            start = t0 + (start - t0) * ratio
            inflight[F_START, i] = start
        depart = t0 + (depart - t0) * ratio
        inflight[F_DEPART, i] = depart
        recv = max(depart + new_prop, previous_recv + (depart - start))
        inflight[F_RECV, i] = recv
        previous_recv = recv
    if fstate[LINK_FREE] > t0:
        fstate[LINK_FREE] = t0 + (fstate[LINK_FREE] - t0) * ratio


@njit(cache=True)
def simulate_interval(
    t0,
    t1,
    target_bps,
    capacity,
    prop,
    loss_prob,
    queue_bytes,
    packet_bytes,
    fps,
    pacing_factor,
    frame_factors,
    uniforms,
    fstate,
    istate,
    pending,
    inflight,
    delivered,
    stats,
):
    """Advance the sender and the link from ``t0`` to ``t1`` at constant target, capacity and delay.

    Tables are float64 ``(rows, capacity)`` arrays that the caller keeps large enough: ``pending`` and
    ``inflight`` must have room for every packet of the frames captured in ``[t0, t1)`` on top of
    those they hold, ``delivered`` for everything in flight plus those packets.

    :param t0: start of the interval (s)
    :param t1: end of the interval (s)
    :param target_bps: encoder target and pacer base rate (bit/s)
    :param capacity: link rate during the interval (bytes/s)
    :param prop: one-way propagation delay for packets departing in the interval (s)
    :param loss_prob: random loss probability per packet
    :param queue_bytes: drop-tail queue size (bytes)
    :param packet_bytes: largest packet payload (bytes)
    :param fps: frames per second
    :param pacing_factor: pacer rate / target
    :param frame_factors: size factors of the next frames (at least one per frame captured in the
        interval)
    :param uniforms: U(0, 1) draws for the loss decisions (at least one per packet reaching the link)
    :param fstate: float state (link free time, pacer free time, last reception, capacity, delay)
    :param istate: integer state (pending and in-flight counts, next sequence number, next frame)
    :param pending: packets released by the encoder, not yet at the link
    :param inflight: packets accepted by the link, not yet fully received
    :param delivered: output: packets received in the interval (send, recv, size, seq)
    :param stats: output, overwritten: the interval's statistics (see the index constants)
    """
    for k in range(STATS_SIZE):
        stats[k] = 0.0
    if fstate[CAPACITY] != capacity or fstate[PROP] != prop:
        if fstate[CAPACITY] > 0.0:
            _rescale_queue(t0, fstate[CAPACITY], capacity, prop, fstate, istate, inflight)
        fstate[CAPACITY] = capacity
        fstate[PROP] = prop

    # encoder and pacer: frames captured in [t0, t1)
    n_pending = istate[N_PENDING]
    frames_used = 0
    pacing_bytes_per_s = pacing_factor * target_bps / 8.0
    while istate[NEXT_FRAME] / fps < t1:
        capture = istate[NEXT_FRAME] / fps
        frame_size = target_bps / 8.0 / fps * frame_factors[frames_used]
        frames_used += 1
        istate[NEXT_FRAME] += 1
        n_packets = max(1, int(math.ceil(frame_size / packet_bytes)))
        size = frame_size / n_packets
        for _ in range(n_packets):
            send = max(capture, fstate[PACER_FREE])
            fstate[PACER_FREE] = send + size / pacing_bytes_per_s
            pending[P_SEND, n_pending] = send
            pending[P_SIZE, n_pending] = size
            pending[P_SEQ, n_pending] = istate[NEXT_SEQ]
            istate[NEXT_SEQ] += 1
            n_pending += 1
    stats[FRAMES_USED] = frames_used

    # link: packets reaching the bottleneck in [t0, t1), in send order
    n_inflight = istate[N_INFLIGHT]
    previous_recv = inflight[F_RECV, n_inflight - 1] if n_inflight > 0 else fstate[LAST_RECV]
    processed = 0
    uniforms_used = 0
    while processed < n_pending and pending[P_SEND, processed] < t1:
        send = pending[P_SEND, processed]
        size = pending[P_SIZE, processed]
        seq = pending[P_SEQ, processed]
        processed += 1
        stats[BYTES_SENT] += size
        stats[PACKETS_SENT] += 1.0
        lost = uniforms[uniforms_used] < loss_prob
        uniforms_used += 1
        if lost:
            stats[PACKETS_LOST] += 1.0
            continue
        backlog = capacity * max(fstate[LINK_FREE] - send, 0.0)
        if backlog + size > queue_bytes:
            stats[PACKETS_DROPPED] += 1.0
            continue
        start = max(send, fstate[LINK_FREE])
        depart = start + size / capacity
        fstate[LINK_FREE] = depart
        recv = max(depart + prop, previous_recv + (depart - start))
        previous_recv = recv
        inflight[F_SEND, n_inflight] = send
        inflight[F_SIZE, n_inflight] = size
        inflight[F_SEQ, n_inflight] = seq
        inflight[F_START, n_inflight] = start
        inflight[F_DEPART, n_inflight] = depart
        inflight[F_RECV, n_inflight] = recv
        n_inflight += 1
    stats[UNIFORMS_USED] = uniforms_used
    for i in range(processed, n_pending):
        for row in range(3):
            pending[row, i - processed] = pending[row, i]
    istate[N_PENDING] = n_pending - processed

    # receiver: bytes arriving in [t0, t1], packets completed by t1
    n_delivered = 0
    for i in range(n_inflight):
        recv = inflight[F_RECV, i]
        service = inflight[F_DEPART, i] - inflight[F_START, i]
        first_byte = recv - service
        if first_byte >= t1:
            break
        overlap = min(recv, t1) - max(first_byte, t0)
        if overlap > 0.0:
            stats[BYTES_RECEIVED] += inflight[F_SIZE, i] * overlap / service
        if recv > t1:
            break
        delivered[O_SEND, n_delivered] = inflight[F_SEND, i]
        delivered[O_RECV, n_delivered] = recv
        delivered[O_SIZE, n_delivered] = inflight[F_SIZE, i]
        delivered[O_SEQ, n_delivered] = inflight[F_SEQ, i]
        stats[DELAY_SUM] += recv - inflight[F_SEND, i]
        n_delivered += 1
        fstate[LAST_RECV] = recv
    stats[PACKETS_RECEIVED] = n_delivered
    for i in range(n_delivered, n_inflight):
        for row in range(6):
            inflight[row, i - n_delivered] = inflight[row, i]
    n_inflight -= n_delivered
    istate[N_INFLIGHT] = n_inflight
    stats[OLDEST_INFLIGHT_SEND] = inflight[F_SEND, 0] if n_inflight > 0 else np.inf
    return n_delivered


class LinkState:
    """The sender's and the link's state between intervals, with tables that grow on demand.

    :param initial_rows: starting room of each packet table
    """

    def __init__(self, initial_rows: int = 1024):
        self.fstate = np.zeros(FLOAT_STATE_SIZE)
        self.istate = np.zeros(INT_STATE_SIZE, dtype=np.int64)
        self.pending = np.zeros((3, initial_rows))
        self.inflight = np.zeros((6, initial_rows))
        self.delivered = np.zeros((4, initial_rows))
        self.stats = np.zeros(STATS_SIZE)

    def reset(self) -> None:
        """Empty the sender and the link (time 0, nothing sent)."""
        self.fstate[:] = 0.0
        self.istate[:] = 0

    def reserve(self, new_packets: int) -> None:
        """Make room for ``new_packets`` more packets in every table (doubling, contents kept)."""
        needed = int(self.istate[N_PENDING] + self.istate[N_INFLIGHT] + new_packets)
        rows = self.pending.shape[1]
        if needed <= rows:
            return
        while rows < needed:
            rows *= 2
        for name in ("pending", "inflight", "delivered"):
            old = getattr(self, name)
            grown = np.zeros((old.shape[0], rows))
            grown[:, : old.shape[1]] = old
            setattr(self, name, grown)

    def backlog_bytes(self, t: float) -> float:
        """Bytes queued at the link at time ``t`` (at or after the last simulated interval's start),
        the packet in service included."""
        return float(self.fstate[CAPACITY] * max(self.fstate[LINK_FREE] - t, 0.0))
