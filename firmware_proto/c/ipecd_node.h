/**
 * @file ipecd_node.h
 *
 * The hardware-independent core of an ipecd protocol v1 encoder node: recognise a SYNC, latch the
 * counts at that instant, build the answer frame with the generated codec (ipecd.h), and carry the
 * "restarted" status bit in the first answers after boot. It touches no register, clock or CAN
 * controller: the MCU project calls it from its CAN receive interrupt and hands the frame it builds
 * to its own transmit routine. See firmware_proto/README.md for the protocol and its timing.
 *
 * Use:
 *   static struct ipecd_node node;
 *   ipecd_node_init(&node, IPECD_NODE_ROBOT_WHEELS);                 // once, at boot
 *
 *   void tick_isr(void) {                                            // a periodic timer, e.g. 100 Hz
 *       accumulate();                                                 // extend the 16-bit counters
 *   }
 *   void can_rx_isr(id, is_ext, is_rtr, data, dlc) {                 // your receive interrupt
 *       int counter = ipecd_node_sync_counter(&node, id, is_ext, is_rtr, data, dlc);
 *       if (counter < 0) return;                                      // not a SYNC for us
 *       accumulate();                                                 // the counts at this instant
 *       ipecd_node_latch_wheels(&node, (uint8_t)counter,              // at once: this is the instant
 *                               left_count, right_count, faults());
 *       struct ipecd_frame f;
 *       if (ipecd_node_answer(&node, &f)) can_send(f.id, f.data, f.dlc);
 *   }
 *
 * where accumulate() calls ipecd_ticks_accumulate() for each wheel (left_count = ...), and the two
 * interrupts do not preempt each other. The counts must go on accumulating while no SYNC comes (SYNCs
 * pause: a link down, a stalled host, a master that stops): a 16-bit counter extended only at SYNC
 * loses 65536 counts at each wrap during a pause. firmware_proto/README.md has the whole example.
 *
 * If the answer is built outside the interrupt, protect the latch/answer pair from each other
 * (e.g. mask the CAN interrupt around ipecd_node_answer()).
 */

#ifndef IPECD_NODE_H
#define IPECD_NODE_H

#ifdef __cplusplus
extern "C" {
#endif

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#include "ipecd.h"

/** Answers after boot that carry the restarted bit (status bit 7). */
#define IPECD_NODE_RESTART_ANSWERS (3u)

/** Wheel counts travel modulo 2^24. */
#define IPECD_TICKS_MASK (0xFFFFFFu)

/** Fault bits an application may report (the status byte's low bits). */
#define IPECD_WHEELS_FAULT_LEFT (0x01u)
#define IPECD_WHEELS_FAULT_RIGHT (0x02u)
#define IPECD_JOINT_FAULT_SENSOR (0x01u)

enum ipecd_node_kind {
    IPECD_NODE_ROBOT_WHEELS,
    IPECD_NODE_TRAILER_WHEELS,
    IPECD_NODE_JOINT_ANGLE
};

/** A classic CAN frame with an 11-bit identifier, ready for the controller. */
struct ipecd_frame {
    uint32_t id;
    uint8_t dlc;
    uint8_t data[8];
};

/** A node's whole state; initialise it with ipecd_node_init(). */
struct ipecd_node {
    enum ipecd_node_kind kind;
    uint32_t sync_id;             /* SYNC identifier (default IPECD_SYNC_FRAME_ID) */
    uint32_t answer_id;           /* this node's frame identifier (default from the DBC) */
    uint8_t restart_answers_left; /* answers that still carry the restarted bit */
    bool latched;                 /* a latched sample waits for ipecd_node_answer() */
    uint8_t sync_counter;         /* the counter of the SYNC latched */
    uint32_t value_a;             /* left_ticks (mod 2^24), or angle_raw */
    uint32_t value_b;             /* right_ticks (mod 2^24); unused by the joint node */
    uint8_t faults;               /* fault bits latched, reserved bits already cleared */
    bool last_answer_restarted;   /* the last answer built carried the restarted bit */
};

/** Reset the node as after boot: default identifiers, restarted bit armed, nothing latched. */
void ipecd_node_init(struct ipecd_node *node, enum ipecd_node_kind kind);

/** The largest 11-bit identifier: every identifier of the protocol is a standard one. */
#define IPECD_NODE_ID_MAX (0x7FFu)

/**
 * Use configured identifiers instead of the DBC's defaults (the daemon's can.ids). Returns 0, or
 * -EINVAL, leaving the node's identifiers as they were, for identifiers the daemon refuses too: one
 * above IPECD_NODE_ID_MAX (0x7FF), or an answer_id equal to sync_id. (The daemon also refuses two
 * nodes on one identifier; a node knows only its own.) The result was void before: callers that
 * ignore it compile unchanged, but should check it, since a node left on its old identifiers
 * answers no SYNC of the configured master, or the wrong one.
 */
int ipecd_node_set_ids(struct ipecd_node *node, uint32_t sync_id, uint32_t answer_id);

/**
 * The counter (0..255) of a received frame if it is a valid SYNC for this node, else -1: another
 * identifier, an extended or remote frame, or a DLC other than 1 (a SYNC without a counter is not
 * answered). For a controller that receives classic CAN frames only; on a CAN FD controller use
 * ipecd_node_sync_counter_fd().
 */
int ipecd_node_sync_counter(const struct ipecd_node *node, uint32_t id, bool is_extended, bool is_remote,
                            const uint8_t *data, uint8_t dlc);

/**
 * ipecd_node_sync_counter() for a controller that also receives CAN FD frames: a SYNC is a classic
 * frame, so an FD frame (`is_fd`) is never one (-1), whatever its identifier and length. The daemon
 * does not take an FD frame as a SYNC either, so a node that answered one would answer a SYNC the
 * daemon never saw.
 */
int ipecd_node_sync_counter_fd(const struct ipecd_node *node, uint32_t id, bool is_extended, bool is_remote,
                               bool is_fd, const uint8_t *data, uint8_t dlc);

/**
 * Latch a wheels node's counts for the SYNC with this counter. The counts, forward counting up, are
 * reduced modulo 2^24, so they must come from a counter whose modulus is a multiple of 2^24: the
 * output of ipecd_ticks_accumulate(), or a 32-bit hardware counter. A narrower one (a 16-bit timer's
 * CNT) cannot be passed as is: its wrap from 65535 to 0 would read as -65535 counts. Fault bits other
 * than IPECD_WHEELS_FAULT_LEFT/RIGHT are dropped. Returns 0, or -EINVAL on a joint node.
 */
int ipecd_node_latch_wheels(struct ipecd_node *node, uint8_t sync_counter, uint32_t left_ticks,
                            uint32_t right_ticks, uint8_t faults);

/** Latch the joint node's raw angle; fault bits other than IPECD_JOINT_FAULT_SENSOR are dropped. */
int ipecd_node_latch_joint(struct ipecd_node *node, uint8_t sync_counter, uint16_t angle_raw, uint8_t faults);

/**
 * Build the answer to the latched SYNC into `out`; true if there was one. Each answer consumes the
 * latch, and the first IPECD_NODE_RESTART_ANSWERS answers after init carry the restarted bit. A call
 * with nothing latched builds nothing and spends nothing.
 *
 * The restarted bit is spent when the frame is built, not when it is sent: the core cannot see the
 * controller. If can_send() fails, keep `out` and send that same frame again (calling this again
 * builds nothing: the latch is consumed) until it is queued or the next SYNC comes. If it is given up,
 * call ipecd_node_answer_not_sent() before the next answer is built.
 */
bool ipecd_node_answer(struct ipecd_node *node, struct ipecd_frame *out);

/**
 * The last frame ipecd_node_answer() built was never sent (given up): if it carried the restarted
 * bit, the next answer carries it instead, so that the IPECD_NODE_RESTART_ANSWERS flagged answers
 * are ones that reached the controller. Only for the last frame built; a second call, or one after
 * an answer without the bit, does nothing.
 */
void ipecd_node_answer_not_sent(struct ipecd_node *node);

/**
 * Extend a 16-bit hardware quadrature counter into the 24-bit cumulative count: add the signed
 * 16-bit difference since `*last_hw` (negated if `reversed`, for a mirrored wheel) to `total`.
 * Returns the new total modulo 2^24. Call it at least once per 32767 counts of motion, whether SYNCs
 * come or not: from a periodic timer fast enough for the fastest the wheel turns (8000 counts per
 * revolution at radius 0.075 m and 3 m/s: 50930 counts/s, so at least every 0.64 s; 100 Hz is ample),
 * and once more at each SYNC for the latch. The encoder timer's overflow interrupt alone is not
 * enough: between two overflows in one direction the counter moves a whole 2^16, which reads as 0.
 */
uint32_t ipecd_ticks_accumulate(uint32_t total, uint16_t *last_hw, uint16_t hw_now, bool reversed);

#ifdef __cplusplus
}
#endif

#endif
