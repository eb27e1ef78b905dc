/**
 * @file ipecd_node.c
 *
 * The hardware-independent encoder node core (see ipecd_node.h). Every byte layout comes from the
 * codec generated from ipecd.dbc; this file only decides what goes into the signals.
 */

#include "ipecd_node.h"

#include <string.h>

static uint32_t default_answer_id(enum ipecd_node_kind kind)
{
    switch (kind) {
    case IPECD_NODE_ROBOT_WHEELS:
        return IPECD_ROBOT_WHEELS_FRAME_ID;
    case IPECD_NODE_TRAILER_WHEELS:
        return IPECD_TRAILER_WHEELS_FRAME_ID;
    default:
        return IPECD_JOINT_ANGLE_FRAME_ID;
    }
}

void ipecd_node_init(struct ipecd_node *node, enum ipecd_node_kind kind)
{
    memset(node, 0, sizeof(*node));
    node->kind = kind;
    node->sync_id = IPECD_SYNC_FRAME_ID;
    node->answer_id = default_answer_id(kind);
    node->restart_answers_left = IPECD_NODE_RESTART_ANSWERS;
}

int ipecd_node_set_ids(struct ipecd_node *node, uint32_t sync_id, uint32_t answer_id)
{
    if (sync_id > IPECD_NODE_ID_MAX || answer_id > IPECD_NODE_ID_MAX || sync_id == answer_id) {
        return -EINVAL;
    }
    node->sync_id = sync_id;
    node->answer_id = answer_id;
    return 0;
}

int ipecd_node_sync_counter(const struct ipecd_node *node, uint32_t id, bool is_extended, bool is_remote,
                            const uint8_t *data, uint8_t dlc)
{
    return ipecd_node_sync_counter_fd(node, id, is_extended, is_remote, false, data, dlc);
}

int ipecd_node_sync_counter_fd(const struct ipecd_node *node, uint32_t id, bool is_extended, bool is_remote,
                               bool is_fd, const uint8_t *data, uint8_t dlc)
{
    struct ipecd_sync_t sync;

    if (id != node->sync_id || is_extended || is_remote || is_fd || dlc != IPECD_SYNC_LENGTH) {
        return -1;
    }
    if (ipecd_sync_unpack(&sync, data, dlc) != 0) {
        return -1;
    }
    return sync.counter;
}

int ipecd_node_latch_wheels(struct ipecd_node *node, uint8_t sync_counter, uint32_t left_ticks,
                            uint32_t right_ticks, uint8_t faults)
{
    if (node->kind == IPECD_NODE_JOINT_ANGLE) {
        return -EINVAL;
    }
    node->sync_counter = sync_counter;
    node->value_a = left_ticks & IPECD_TICKS_MASK;
    node->value_b = right_ticks & IPECD_TICKS_MASK;
    node->faults = faults & (IPECD_WHEELS_FAULT_LEFT | IPECD_WHEELS_FAULT_RIGHT);
    node->latched = true;
    return 0;
}

int ipecd_node_latch_joint(struct ipecd_node *node, uint8_t sync_counter, uint16_t angle_raw, uint8_t faults)
{
    if (node->kind != IPECD_NODE_JOINT_ANGLE) {
        return -EINVAL;
    }
    node->sync_counter = sync_counter;
    node->value_a = angle_raw;
    node->value_b = 0;
    node->faults = faults & IPECD_JOINT_FAULT_SENSOR;
    node->latched = true;
    return 0;
}

/* ROBOT_WHEELS and TRAILER_WHEELS share one layout but are separate messages in the DBC. */
static int pack_wheels(const struct ipecd_node *node, uint8_t restarted, uint8_t *dst)
{
    uint8_t left_fault = (node->faults & IPECD_WHEELS_FAULT_LEFT) ? 1u : 0u;
    uint8_t right_fault = (node->faults & IPECD_WHEELS_FAULT_RIGHT) ? 1u : 0u;

    if (node->kind == IPECD_NODE_ROBOT_WHEELS) {
        struct ipecd_robot_wheels_t msg = {
            .left_ticks = node->value_a, .right_ticks = node->value_b, .sync_counter = node->sync_counter,
            .left_fault = left_fault, .right_fault = right_fault, .restarted = restarted};
        return ipecd_robot_wheels_pack(dst, &msg, IPECD_ROBOT_WHEELS_LENGTH);
    }
    struct ipecd_trailer_wheels_t msg = {
        .left_ticks = node->value_a, .right_ticks = node->value_b, .sync_counter = node->sync_counter,
        .left_fault = left_fault, .right_fault = right_fault, .restarted = restarted};
    return ipecd_trailer_wheels_pack(dst, &msg, IPECD_TRAILER_WHEELS_LENGTH);
}

static int pack_joint(const struct ipecd_node *node, uint8_t restarted, uint8_t *dst)
{
    uint8_t sensor_fault = (node->faults & IPECD_JOINT_FAULT_SENSOR) ? 1u : 0u;
    struct ipecd_joint_angle_t msg = {
        .angle_raw = (uint16_t)node->value_a, .sync_counter = node->sync_counter,
        .sensor_fault = sensor_fault, .restarted = restarted};
    return ipecd_joint_angle_pack(dst, &msg, IPECD_JOINT_ANGLE_LENGTH);
}

bool ipecd_node_answer(struct ipecd_node *node, struct ipecd_frame *out)
{
    uint8_t restarted = node->restart_answers_left > 0u ? 1u : 0u;
    int dlc;

    if (!node->latched) {
        return false;
    }
    memset(out, 0, sizeof(*out));
    if (node->kind == IPECD_NODE_JOINT_ANGLE) {
        dlc = pack_joint(node, restarted, out->data);
    } else {
        dlc = pack_wheels(node, restarted, out->data);
    }
    if (dlc < 0) {
        return false;
    }
    out->id = node->answer_id;
    out->dlc = (uint8_t)dlc;
    node->latched = false;
    node->last_answer_restarted = restarted != 0u;
    if (restarted) {
        node->restart_answers_left--;
    }
    return true;
}

void ipecd_node_answer_not_sent(struct ipecd_node *node)
{
    if (node->last_answer_restarted) {
        node->last_answer_restarted = false;
        node->restart_answers_left++;
    }
}

uint32_t ipecd_ticks_accumulate(uint32_t total, uint16_t *last_hw, uint16_t hw_now, bool reversed)
{
    /* The difference modulo 2^16 read as signed is the motion since the last call, across a wrap. */
    int32_t delta = (int16_t)(uint16_t)(hw_now - *last_hw);

    *last_hw = hw_now;
    if (reversed) {
        delta = -delta;
    }
    return (total + (uint32_t)delta) & IPECD_TICKS_MASK;
}
