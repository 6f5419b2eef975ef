/*
 * episode.c - drives one aeronav episode through the C ABI against views it renders itself.
 *
 * The "world" here is a procedural ground: a grid of city blocks with hashed roof colours
 * separated by grey roads, and one red roof (the goal of the instruction). Every step renders
 * the nadir view under the current pose (row 0 is the edge ahead), hands it to the navigator,
 * and follows the decision: MOVE flies to the target pose, ASK is answered with the goal's
 * bearing and distance, STOP ends the episode. The CityNav pipeline also gets a landmark map
 * (the goal, the explored area and the drone's pose and heading drawn top-down).
 *
 * Build (dynamic):  gcc -std=c11 -Wall -Wextra -pedantic -I runtime/capi/include \
 *                       runtime/capi/examples/episode.c -L DIR -laeronav -Wl,-rpath,DIR -lm
 * Build (static):   gcc ... episode.c DIR/libaeronav.a -lpthread -ldl -lm -lrt -lgcc_s -lc
 * Run:              AERONAV_PLUGIN_PATH=DIR_WITH_PLUGINS ./episode models/tiny [options]
 *
 * Exits 0 when the episode ends with STOP or reaches the step limit, 1 on any error.
 */

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "aeronav.h"

#define VIEW_SIDE 224
/* Deliberately not 3 * width: the ABI takes a row stride, and padded rows must work. */
#define VIEW_STRIDE (VIEW_SIDE * 3 + 13)
#define MAP_SIDE 112
#define MAP_METRES 410.0
#define PI 3.14159265358979323846

static const double GOAL_X = 140.0, GOAL_Y = 210.0, GOAL_RADIUS = 18.0;

typedef struct {
    uint8_t r, g, b;
} rgb;

static uint32_t hash2(int32_t a, int32_t b) {
    uint32_t h = (uint32_t)a * 0x9E3779B1u ^ ((uint32_t)b * 0x85EBCA77u);
    h ^= h >> 15;
    h *= 0x2C1B3C6Du;
    h ^= h >> 12;
    return h;
}

/* The ground colour at world point (x, y): 50 m blocks with 10 m roads, textured roofs. */
static rgb ground(double x, double y) {
    double dx = x - GOAL_X, dy = y - GOAL_Y;
    if (dx * dx + dy * dy < GOAL_RADIUS * GOAL_RADIUS) {
        rgb red = {200, 30, 25};
        return red;
    }
    double bx = floor(x / 50.0), by = floor(y / 50.0);
    double fx = x - bx * 50.0, fy = y - by * 50.0;
    if (fx < 10.0 || fy < 10.0) {
        uint8_t v = (uint8_t)(110 + ((int)(x * 0.5 + y * 0.5) & 7));
        rgb road = {v, v, v};
        return road;
    }
    uint32_t h = hash2((int32_t)bx, (int32_t)by);
    int stripe = ((int)floor(fx / 4.0) + (int)floor(fy / 4.0)) & 1;
    rgb roof = {(uint8_t)(60 + (h & 0x7F) + stripe * 20), (uint8_t)(60 + ((h >> 8) & 0x7F)),
                (uint8_t)(50 + ((h >> 16) & 0x5F))};
    return roof;
}

/* Nadir view under `pose`: a square of side 2 * z metres, rotated to the heading. */
static void render_view(uint8_t *pixels, const aeronav_pose *pose) {
    double side = 2.0 * (pose->z > 5.0 ? pose->z : 5.0);
    double yaw = pose->yaw_deg * PI / 180.0;
    double hx = sin(yaw), hy = cos(yaw);  /* ahead */
    double rx = cos(yaw), ry = -sin(yaw); /* to the right */
    for (int r = 0; r < VIEW_SIDE; r++) {
        double ahead = (0.5 - (r + 0.5) / VIEW_SIDE) * side;
        uint8_t *row = pixels + (size_t)r * VIEW_STRIDE;
        for (int c = 0; c < VIEW_SIDE; c++) {
            double right = ((c + 0.5) / VIEW_SIDE - 0.5) * side;
            rgb px = ground(pose->x + ahead * hx + right * rx, pose->y + ahead * hy + right * ry);
            row[3 * c] = px.r;
            row[3 * c + 1] = px.g;
            row[3 * c + 2] = px.b;
        }
        memset(row + 3 * VIEW_SIDE, 0xAB, VIEW_STRIDE - 3 * VIEW_SIDE); /* padding: never read */
    }
}

/* Top-down landmark map centred on the start: dimmed ground, explored cells brighter, the goal in
 * red, the drone white with its heading. */
static void render_map(uint8_t *pixels, const aeronav_pose *pose, const uint8_t *explored) {
    double ppm = MAP_SIDE / MAP_METRES;
    for (int r = 0; r < MAP_SIDE; r++) {
        for (int c = 0; c < MAP_SIDE; c++) {
            double x = (c + 0.5) / ppm - MAP_METRES / 2, y = MAP_METRES / 2 - (r + 0.5) / ppm;
            rgb g = ground(x, y);
            int k = explored[r * MAP_SIDE + c] ? 1 : 3;
            uint8_t *p = pixels + 3 * (r * MAP_SIDE + c);
            double dx = x - GOAL_X, dy = y - GOAL_Y;
            int goal = dx * dx + dy * dy < GOAL_RADIUS * GOAL_RADIUS;
            p[0] = goal ? 255 : (uint8_t)(g.r / k);
            p[1] = goal ? 0 : (uint8_t)(g.g / k);
            p[2] = goal ? 0 : (uint8_t)(g.b / k);
        }
    }
    double yaw = pose->yaw_deg * PI / 180.0;
    for (int t = 0; t <= 8; t++) {
        double x = pose->x + t * 2.0 * sin(yaw), y = pose->y + t * 2.0 * cos(yaw);
        int c = (int)floor((x + MAP_METRES / 2) * ppm), r = (int)floor((MAP_METRES / 2 - y) * ppm);
        if (r >= 0 && r < MAP_SIDE && c >= 0 && c < MAP_SIDE)
            memset(pixels + 3 * (r * MAP_SIDE + c), 255, 3);
    }
}

static void mark_explored(uint8_t *explored, const aeronav_pose *pose) {
    double ppm = MAP_SIDE / MAP_METRES, half = pose->z;
    for (int r = 0; r < MAP_SIDE; r++)
        for (int c = 0; c < MAP_SIDE; c++) {
            double x = (c + 0.5) / ppm - MAP_METRES / 2, y = MAP_METRES / 2 - (r + 0.5) / ppm;
            if (fabs(x - pose->x) <= half && fabs(y - pose->y) <= half)
                explored[r * MAP_SIDE + c] = 1;
        }
}

static const char *action_name(aeronav_action a) {
    switch (a) {
    case AERONAV_ACTION_MOVE:
        return "MOVE";
    case AERONAV_ACTION_ASK:
        return "ASK";
    case AERONAV_ACTION_STOP:
        return "STOP";
    default:
        return "NONE";
    }
}

static void print_decision(const aeronav_decision *d) {
    printf("step %zu: %s", d->step, action_name(d->action));
    if (d->action == AERONAV_ACTION_MOVE)
        printf(" to (%.1f, %.1f, %.1f) yaw %.1f", d->target.x, d->target.y, d->target.z,
               d->target.yaw_deg);
    if (d->question)
        printf(" \"%s\"", d->question);
    if (d->stop_reason)
        printf(" (%s)", d->stop_reason);
    if (d->token)
        printf(" token %s", d->token);
    if (!isnan(d->progress))
        printf(" progress %.3f", d->progress);
    if (!isnan(d->stop_probability))
        printf(" stop %.3f", d->stop_probability);
    printf(" [%.1f ms", d->total_ms);
    for (size_t i = 0; i < d->n_timings; i++)
        printf("%s %s %.1f", i ? "," : ":", d->timings[i].stage, d->timings[i].milliseconds);
    printf("]%s\n", d->ran_model ? "" : " (queued action)");
}

static int fail(const char *what, aeronav_status s) {
    fprintf(stderr, "%s failed: %s: %s\n", what, aeronav_status_name((int)s), aeronav_last_error());
    return 1;
}

static void usage(const char *argv0) {
    fprintf(stderr,
            "usage: %s BUNDLE_DIR [--pipeline default|aerialvla|citynav] [--max-steps N]\n"
            "       [--no-ask] [--plugin-dir DIRS] [--threads N] [--instruction TEXT]\n",
            argv0);
}

int main(int argc, char **argv) {
    if (argc < 2) {
        usage(argv[0]);
        return 2;
    }
    const char *bundle = argv[1];
    const char *instruction = "Fly to the building with the red roof north-east of the start.";
    int max_steps = 12;
    aeronav_params params = aeronav_default_params();
    for (int i = 2; i < argc; i++) {
        const char *a = argv[i];
        const char *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!strcmp(a, "--no-ask")) {
            params.ask_enabled = false;
            continue;
        }
        if (!v) {
            usage(argv[0]);
            return 2;
        }
        i++;
        if (!strcmp(a, "--pipeline")) {
            if (!strcmp(v, "aerialvla"))
                params.pipeline = AERONAV_PIPELINE_AERIALVLA;
            else if (!strcmp(v, "citynav"))
                params.pipeline = AERONAV_PIPELINE_CITYNAV;
            else if (!strcmp(v, "default"))
                params.pipeline = AERONAV_PIPELINE_BUNDLE_DEFAULT;
            else {
                usage(argv[0]);
                return 2;
            }
        } else if (!strcmp(a, "--max-steps")) {
            max_steps = atoi(v);
        } else if (!strcmp(a, "--plugin-dir")) {
            params.plugin_dir = v;
        } else if (!strcmp(a, "--threads")) {
            params.intra_op_threads = atoi(v);
        } else if (!strcmp(a, "--instruction")) {
            instruction = v;
        } else {
            usage(argv[0]);
            return 2;
        }
    }

    if (aeronav_abi_version() != AERONAV_ABI_VERSION) {
        fprintf(stderr, "library ABI %u, header ABI %u\n", aeronav_abi_version(),
                (unsigned)AERONAV_ABI_VERSION);
        return 1;
    }
    printf("aeronav %s (C ABI %u), bundle %s\n", aeronav_version(), aeronav_abi_version(), bundle);

    aeronav_navigator *nav = NULL;
    aeronav_status s = aeronav_navigator_new(bundle, &params, &nav);
    if (s != AERONAV_OK)
        return fail("aeronav_navigator_new", s);
    aeronav_pipeline pipeline;
    if ((s = aeronav_navigator_pipeline(nav, &pipeline)) != AERONAV_OK) {
        aeronav_navigator_free(nav);
        return fail("aeronav_navigator_pipeline", s);
    }
    int citynav = pipeline == AERONAV_PIPELINE_CITYNAV;
    printf("pipeline %s\n", citynav ? "citynav" : "aerialvla");

    aeronav_pose pose = {0.0, 0.0, citynav ? 40.0 : 60.0, 30.0};
    aeronav_episode *ep = NULL;
    s = aeronav_episode_begin(nav, instruction, &pose, &ep);
    /* The episode keeps what it needs: the navigator handle can go now. */
    aeronav_navigator_free(nav);
    if (s != AERONAV_OK)
        return fail("aeronav_episode_begin", s);

    uint8_t *pixels = malloc((size_t)VIEW_STRIDE * VIEW_SIDE);
    uint8_t *map = malloc((size_t)3 * MAP_SIDE * MAP_SIDE);
    uint8_t *explored = calloc((size_t)MAP_SIDE * MAP_SIDE, 1);
    if (!pixels || !map || !explored) {
        fprintf(stderr, "out of memory\n");
        return 1;
    }
    aeronav_image view = {pixels, (size_t)VIEW_STRIDE * VIEW_SIDE, VIEW_SIDE, VIEW_SIDE,
                          VIEW_STRIDE};
    aeronav_image landmark = {map, (size_t)3 * MAP_SIDE * MAP_SIDE, MAP_SIDE, MAP_SIDE,
                              3 * MAP_SIDE};
    aeronav_decision d = {.struct_size = sizeof d};
    int rc = 0, stopped = 0, questions = 0, decisions = 0;

    /* Bad input is an error status with a message, not a crash: a stride shorter than a row. */
    aeronav_image bad = view;
    bad.stride = 3 * VIEW_SIDE - 1;
    s = aeronav_episode_step(ep, &bad, &pose, &d);
    if (s != AERONAV_ERR_INVALID_INPUT) {
        fprintf(stderr, "a short stride gave %s, expected AERONAV_ERR_INVALID_INPUT\n",
                aeronav_status_name((int)s));
        rc = 1;
        goto done;
    }
    printf("refused as expected: %s\n", aeronav_last_error());

    render_view(pixels, &pose);
    while (decisions < max_steps) {
        if (citynav) {
            mark_explored(explored, &pose);
            render_map(map, &pose, explored);
            s = aeronav_episode_step_citynav(ep, &view, &landmark, &pose, &d);
        } else {
            s = aeronav_episode_step(ep, &view, &pose, &d);
        }
        if (s != AERONAV_OK) {
            rc = fail("aeronav_episode_step", s);
            goto done;
        }
        decisions++;
        print_decision(&d);
        if (d.action == AERONAV_ACTION_MOVE) {
            pose = d.target;
            render_view(pixels, &pose);
        } else if (d.action == AERONAV_ACTION_ASK) {
            double dx = GOAL_X - pose.x, dy = GOAL_Y - pose.y;
            double bearing = fmod(atan2(dx, dy) * 180.0 / PI + 360.0, 360.0);
            char answer[160];
            snprintf(answer, sizeof answer,
                     "The red roof is %.0f metres away, bearing %.0f degrees; fly that way.",
                     sqrt(dx * dx + dy * dy), bearing);
            printf("  answer: %s\n", answer);
            if ((s = aeronav_episode_answer(ep, answer)) != AERONAV_OK) {
                rc = fail("aeronav_episode_answer", s);
                goto done;
            }
            questions++;
        } else if (d.action == AERONAV_ACTION_STOP) {
            stopped = 1;
            break;
        }
    }

    const char *record = NULL;
    if ((s = aeronav_episode_record_json(ep, &record)) != AERONAV_OK) {
        rc = fail("aeronav_episode_record_json", s);
        goto done;
    }
    printf("episode %s after %d decisions (%d questions); final pose (%.1f, %.1f, %.1f) yaw %.1f, "
           "%.1f m from the goal; record %zu bytes of JSON\n",
           stopped ? "stopped" : "reached the step limit", decisions, questions, pose.x, pose.y,
           pose.z, pose.yaw_deg, hypot(GOAL_X - pose.x, GOAL_Y - pose.y), strlen(record));

done:
    aeronav_episode_free(ep);
    free(pixels);
    free(map);
    free(explored);
    return rc;
}
