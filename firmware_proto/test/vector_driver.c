/*
 * A host-side driver that lets tests/test_firmware_c.py run the firmware C (the generated codec and
 * the node core) over the golden vectors. It reads one command per line on stdin and answers each
 * with one line on stdout; hex strings are bytes in frame order, "-" for no bytes.
 *
 *   pack SYNC <counter>                                    -> <hex>
 *   pack ROBOT_WHEELS|TRAILER_WHEELS <left> <right> <counter> <status>   -> <hex>
 *   pack JOINT_ANGLE <angle_raw> <counter> <status>        -> <hex>
 *   unpack <MESSAGE> <hex>                                 -> the pack arguments, in decimal
 *   node robot|trailer|joint                               -> ok       (ipecd_node_init)
 *   ids <sync_id> <answer_id>                              -> ok, or the error (ipecd_node_set_ids)
 *   frame <id> <is_extended> <is_remote> <hex> [<is_fd>]   -> <counter or -1>  (with is_fd: the _fd variant)
 *   latch_wheels <counter> <left> <right> <faults>         -> <rc>
 *   latch_joint <counter> <angle_raw> <faults>             -> <rc>
 *   answer                                                 -> <id> <hex>, or none
 *   not_sent                                               -> ok       (ipecd_node_answer_not_sent)
 *   accumulate <total> <last_hw> <hw_now> <reversed>       -> <total> <last_hw>
 *
 * Not part of the firmware: it lives outside c/ so that an MCU project can take c/ whole.
 */

#define _POSIX_C_SOURCE 200809L /* strtok_r */

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "ipecd.h"
#include "ipecd_node.h"

static int parse_hex(const char *hex, uint8_t *out, size_t cap)
{
    size_t n = strlen(hex);

    if (strcmp(hex, "-") == 0) {
        return 0;
    }
    if (n % 2u != 0u || n / 2u > cap) {
        return -1;
    }
    for (size_t i = 0; i < n / 2u; i++) {
        unsigned int byte;
        if (sscanf(hex + 2u * i, "%2x", &byte) != 1) {
            return -1;
        }
        out[i] = (uint8_t)byte;
    }
    return (int)(n / 2u);
}

static void print_hex(const uint8_t *data, int len)
{
    if (len <= 0) {
        printf("-");
    }
    for (int i = 0; i < len; i++) {
        printf("%02x", data[i]);
    }
}

static unsigned long arg(char **save)
{
    char *tok = strtok_r(NULL, " \t\n", save);
    return tok ? strtoul(tok, NULL, 0) : 0ul;
}

static int wheels_status(uint8_t left_fault, uint8_t right_fault, uint8_t restarted)
{
    return left_fault | (right_fault << 1) | (restarted << 7);
}

static void cmd_pack(char **save)
{
    const char *name = strtok_r(NULL, " \t\n", save);
    uint8_t buf[8];
    int len = -1;

    if (name && strcmp(name, "SYNC") == 0) {
        struct ipecd_sync_t m = {.counter = (uint8_t)arg(save)};
        len = ipecd_sync_pack(buf, &m, sizeof(buf));
    } else if (name && strcmp(name, "ROBOT_WHEELS") == 0) {
        struct ipecd_robot_wheels_t m;
        m.left_ticks = (uint32_t)arg(save);
        m.right_ticks = (uint32_t)arg(save);
        m.sync_counter = (uint8_t)arg(save);
        unsigned long status = arg(save);
        m.left_fault = status & 1u;
        m.right_fault = (status >> 1) & 1u;
        m.restarted = (status >> 7) & 1u;
        len = ipecd_robot_wheels_pack(buf, &m, sizeof(buf));
    } else if (name && strcmp(name, "TRAILER_WHEELS") == 0) {
        struct ipecd_trailer_wheels_t m;
        m.left_ticks = (uint32_t)arg(save);
        m.right_ticks = (uint32_t)arg(save);
        m.sync_counter = (uint8_t)arg(save);
        unsigned long status = arg(save);
        m.left_fault = status & 1u;
        m.right_fault = (status >> 1) & 1u;
        m.restarted = (status >> 7) & 1u;
        len = ipecd_trailer_wheels_pack(buf, &m, sizeof(buf));
    } else if (name && strcmp(name, "JOINT_ANGLE") == 0) {
        struct ipecd_joint_angle_t m;
        m.angle_raw = (uint16_t)arg(save);
        m.sync_counter = (uint8_t)arg(save);
        unsigned long status = arg(save);
        m.sensor_fault = status & 1u;
        m.restarted = (status >> 7) & 1u;
        len = ipecd_joint_angle_pack(buf, &m, sizeof(buf));
    }
    if (len < 0) {
        printf("error");
    } else {
        print_hex(buf, len);
    }
}

static void cmd_unpack(char **save)
{
    const char *name = strtok_r(NULL, " \t\n", save);
    const char *hex = strtok_r(NULL, " \t\n", save);
    uint8_t buf[8];
    int len = hex ? parse_hex(hex, buf, sizeof(buf)) : -1;

    if (len < 0 || !name) {
        printf("error");
    } else if (strcmp(name, "SYNC") == 0) {
        struct ipecd_sync_t m;
        if (ipecd_sync_unpack(&m, buf, (size_t)len) == 0) {
            printf("%u", m.counter);
        } else {
            printf("error");
        }
    } else if (strcmp(name, "ROBOT_WHEELS") == 0) {
        struct ipecd_robot_wheels_t m;
        if (ipecd_robot_wheels_unpack(&m, buf, (size_t)len) == 0) {
            printf("%lu %lu %u %d", (unsigned long)m.left_ticks, (unsigned long)m.right_ticks, m.sync_counter,
                   wheels_status(m.left_fault, m.right_fault, m.restarted));
        } else {
            printf("error");
        }
    } else if (strcmp(name, "TRAILER_WHEELS") == 0) {
        struct ipecd_trailer_wheels_t m;
        if (ipecd_trailer_wheels_unpack(&m, buf, (size_t)len) == 0) {
            printf("%lu %lu %u %d", (unsigned long)m.left_ticks, (unsigned long)m.right_ticks, m.sync_counter,
                   wheels_status(m.left_fault, m.right_fault, m.restarted));
        } else {
            printf("error");
        }
    } else if (strcmp(name, "JOINT_ANGLE") == 0) {
        struct ipecd_joint_angle_t m;
        if (ipecd_joint_angle_unpack(&m, buf, (size_t)len) == 0) {
            printf("%u %u %d", m.angle_raw, m.sync_counter, m.sensor_fault | (m.restarted << 7));
        } else {
            printf("error");
        }
    } else {
        printf("error");
    }
}

int main(void)
{
    static struct ipecd_node node;
    char line[256];

    ipecd_node_init(&node, IPECD_NODE_ROBOT_WHEELS);
    while (fgets(line, sizeof(line), stdin)) {
        char *save = NULL;
        const char *cmd = strtok_r(line, " \t\n", &save);

        if (!cmd) {
            continue;
        }
        if (strcmp(cmd, "pack") == 0) {
            cmd_pack(&save);
        } else if (strcmp(cmd, "unpack") == 0) {
            cmd_unpack(&save);
        } else if (strcmp(cmd, "node") == 0) {
            const char *kind = strtok_r(NULL, " \t\n", &save);
            enum ipecd_node_kind k = IPECD_NODE_ROBOT_WHEELS;
            if (kind && strcmp(kind, "trailer") == 0) {
                k = IPECD_NODE_TRAILER_WHEELS;
            } else if (kind && strcmp(kind, "joint") == 0) {
                k = IPECD_NODE_JOINT_ANGLE;
            }
            ipecd_node_init(&node, k);
            printf("ok");
        } else if (strcmp(cmd, "ids") == 0) {
            uint32_t sync_id = (uint32_t)arg(&save);
            int rc = ipecd_node_set_ids(&node, sync_id, (uint32_t)arg(&save));
            if (rc == 0) {
                printf("ok");
            } else {
                printf("%d", rc);
            }
        } else if (strcmp(cmd, "frame") == 0) {
            uint32_t id = (uint32_t)arg(&save);
            bool ext = arg(&save) != 0ul;
            bool rtr = arg(&save) != 0ul;
            const char *hex = strtok_r(NULL, " \t\n", &save);
            const char *fd = strtok_r(NULL, " \t\n", &save);
            uint8_t buf[8];
            int len = hex ? parse_hex(hex, buf, sizeof(buf)) : -1;
            if (len < 0) {
                printf("-2");
            } else if (fd) {
                printf("%d", ipecd_node_sync_counter_fd(&node, id, ext, rtr, strtoul(fd, NULL, 0) != 0ul, buf,
                                                        (uint8_t)len));
            } else {
                printf("%d", ipecd_node_sync_counter(&node, id, ext, rtr, buf, (uint8_t)len));
            }
        } else if (strcmp(cmd, "latch_wheels") == 0) {
            uint8_t counter = (uint8_t)arg(&save);
            uint32_t left = (uint32_t)arg(&save);
            uint32_t right = (uint32_t)arg(&save);
            printf("%d", ipecd_node_latch_wheels(&node, counter, left, right, (uint8_t)arg(&save)));
        } else if (strcmp(cmd, "latch_joint") == 0) {
            uint8_t counter = (uint8_t)arg(&save);
            uint16_t angle = (uint16_t)arg(&save);
            printf("%d", ipecd_node_latch_joint(&node, counter, angle, (uint8_t)arg(&save)));
        } else if (strcmp(cmd, "answer") == 0) {
            struct ipecd_frame f;
            if (ipecd_node_answer(&node, &f)) {
                printf("%lu ", (unsigned long)f.id);
                print_hex(f.data, f.dlc);
            } else {
                printf("none");
            }
        } else if (strcmp(cmd, "not_sent") == 0) {
            ipecd_node_answer_not_sent(&node);
            printf("ok");
        } else if (strcmp(cmd, "accumulate") == 0) {
            uint32_t total = (uint32_t)arg(&save);
            uint16_t last_hw = (uint16_t)arg(&save);
            uint16_t hw = (uint16_t)arg(&save);
            bool reversed = arg(&save) != 0ul;
            total = ipecd_ticks_accumulate(total, &last_hw, hw, reversed);
            printf("%lu %u", (unsigned long)total, last_hw);
        } else {
            printf("error");
        }
        printf("\n");
    }
    return 0;
}
