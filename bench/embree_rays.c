/* Embree 4's own traversal on sppkit's ray files, for
 * bench/embree_build_quality.py: builds the triangles at one build quality and
 * times closest hits and occlusion tests on one thread, one ray per call
 * (rtcIntersect1, rtcOccluded1) and eight per call (rtcIntersect8,
 * rtcOccluded8), medians of REPEATS after an untimed pass.
 *
 *     embree_rays TRIANGLES RAYS medium|high REPEATS
 *
 * TRIANGLES holds little-endian f32 nonuples (three corners), RAYS sextuples
 * (origin, unit direction). The wheel that ships the library (embreex) has no
 * headers, so the few declarations needed are here, as Embree 4's rtcore
 * headers give them: the ray and hit layouts, the enums' values. */
#define _POSIX_C_SOURCE 199309L
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

typedef struct RTCDeviceTy *RTCDevice;
typedef struct RTCSceneTy *RTCScene;
typedef struct RTCGeometryTy *RTCGeometry;
enum { RTC_BUILD_QUALITY_MEDIUM = 1, RTC_BUILD_QUALITY_HIGH = 2 };
enum { RTC_GEOMETRY_TYPE_TRIANGLE = 0 };
enum { RTC_BUFFER_TYPE_INDEX = 0, RTC_BUFFER_TYPE_VERTEX = 1 };
enum { RTC_FORMAT_UINT3 = 0x5003, RTC_FORMAT_FLOAT3 = 0x9003 };
#define INVALID_ID 0xffffffffu

RTCDevice rtcNewDevice(const char *config);
RTCScene rtcNewScene(RTCDevice device);
void rtcSetSceneBuildQuality(RTCScene scene, int quality);
RTCGeometry rtcNewGeometry(RTCDevice device, int type);
void *rtcSetNewGeometryBuffer(RTCGeometry geometry, int type, unsigned slot, int format, size_t stride, size_t count);
void rtcCommitGeometry(RTCGeometry geometry);
unsigned rtcAttachGeometry(RTCScene scene, RTCGeometry geometry);
void rtcReleaseGeometry(RTCGeometry geometry);
void rtcCommitScene(RTCScene scene);

typedef struct __attribute__((aligned(16))) {
    float org[3], tnear, dir[3], time, tfar;
    unsigned mask, id, flags;
} Ray;
/* instID and instPrimID, one level each, and room to spare. */
typedef struct __attribute__((aligned(16))) {
    float normal[3], u, v;
    unsigned prim, geom, instances[4];
} Hit;
typedef struct {
    Ray ray;
    Hit hit;
} RayHit;
typedef struct __attribute__((aligned(32))) {
    float org[3][8], tnear[8], dir[3][8], time[8], tfar[8];
    unsigned mask[8], id[8], flags[8];
    float normal[3][8], u[8], v[8];
    unsigned prim[8], geom[8], instances[4][8];
} RayHit8;
void rtcIntersect1(RTCScene scene, RayHit *rayhit, void *arguments);
void rtcOccluded1(RTCScene scene, Ray *ray, void *arguments);
void rtcIntersect8(const int *valid, RTCScene scene, RayHit8 *rayhit, void *arguments);
void rtcOccluded8(const int *valid, RTCScene scene, RayHit8 *ray, void *arguments);

static double seconds(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

static float *read_floats(const char *path, size_t *count) {
    FILE *file = fopen(path, "rb");
    if (!file) {
        fprintf(stderr, "cannot read %s\n", path);
        exit(1);
    }
    fseek(file, 0, SEEK_END);
    long bytes = ftell(file);
    fseek(file, 0, SEEK_SET);
    float *values = malloc(bytes);
    if (!values || fread(values, 1, bytes, file) != (size_t)bytes) {
        fprintf(stderr, "cannot read %s\n", path);
        exit(1);
    }
    fclose(file);
    *count = bytes / sizeof(float);
    return values;
}

static Ray ray_of(const float *r) {
    Ray ray = {{r[0], r[1], r[2]}, 0.0f, {r[3], r[4], r[5]}, 0.0f, INFINITY, ~0u, 0, 0};
    return ray;
}

/* The rays [first, first + 8) as a packet. */
static void packet_of(const float *rays, size_t first, RayHit8 *packet) {
    memset(packet, 0, sizeof *packet);
    for (int lane = 0; lane < 8; lane++) {
        const float *r = rays + 6 * (first + lane);
        for (int axis = 0; axis < 3; axis++) {
            packet->org[axis][lane] = r[axis];
            packet->dir[axis][lane] = r[3 + axis];
        }
        packet->tfar[lane] = INFINITY;
        packet->mask[lane] = ~0u;
        packet->geom[lane] = INVALID_ID;
    }
}

/* Rays a second of one pass of `kind` (0: closest, 1: occlusion, 2 and 3:
 * the same eight at a time), and how many rays hit. */
static double pass(RTCScene scene, const float *rays, size_t count, int kind, size_t *hits) {
    static const int valid[8] __attribute__((aligned(32))) = {-1, -1, -1, -1, -1, -1, -1, -1};
    *hits = 0;
    double start = seconds();
    if (kind < 2) {
        for (size_t i = 0; i < count; i++) {
            RayHit rayhit = {ray_of(rays + 6 * i), {{0}, 0, 0, INVALID_ID, INVALID_ID, {0}}};
            if (kind == 0) {
                rtcIntersect1(scene, &rayhit, NULL);
                *hits += rayhit.hit.geom != INVALID_ID;
            } else {
                rtcOccluded1(scene, &rayhit.ray, NULL);
                *hits += rayhit.ray.tfar < 0.0f;
            }
        }
    } else {
        for (size_t first = 0; first + 8 <= count; first += 8) {
            RayHit8 packet;
            packet_of(rays, first, &packet);
            if (kind == 2) rtcIntersect8(valid, scene, &packet, NULL);
            else rtcOccluded8(valid, scene, &packet, NULL);
            for (int lane = 0; lane < 8; lane++)
                *hits += kind == 2 ? packet.geom[lane] != INVALID_ID : packet.tfar[lane] < 0.0f;
        }
    }
    return (kind < 2 ? count : count / 8 * 8) / (seconds() - start);
}

static int by_value(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

int main(int argc, char **argv) {
    if (argc != 5 || (strcmp(argv[3], "medium") && strcmp(argv[3], "high")) || atoi(argv[4]) < 1) {
        fprintf(stderr, "usage: embree_rays TRIANGLES RAYS medium|high REPEATS\n");
        return 2;
    }
    size_t triangle_floats, ray_floats;
    float *corners = read_floats(argv[1], &triangle_floats);
    float *rays = read_floats(argv[2], &ray_floats);
    size_t triangles = triangle_floats / 9, count = ray_floats / 6;
    int repeats = atoi(argv[4]);

    RTCDevice device = rtcNewDevice("threads=1");
    RTCScene scene = rtcNewScene(device);
    rtcSetSceneBuildQuality(scene, strcmp(argv[3], "high") ? RTC_BUILD_QUALITY_MEDIUM : RTC_BUILD_QUALITY_HIGH);
    RTCGeometry geometry = rtcNewGeometry(device, RTC_GEOMETRY_TYPE_TRIANGLE);
    float *vertices =
        rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float), 3 * triangles);
    unsigned *indices =
        rtcSetNewGeometryBuffer(geometry, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned), triangles);
    memcpy(vertices, corners, 9 * triangles * sizeof(float));
    for (size_t i = 0; i < 3 * triangles; i++) indices[i] = (unsigned)i;
    rtcCommitGeometry(geometry);
    rtcAttachGeometry(scene, geometry);
    rtcReleaseGeometry(geometry);
    double start = seconds();
    rtcCommitScene(scene);
    printf("build %.3f s\n", seconds() - start);

    static const char *names[] = {"closest, one a call", "occlusion, one a call", "closest, eight a call",
                                  "occlusion, eight a call"};
    for (int kind = 0; kind < 4; kind++) {
        size_t hits;
        pass(scene, rays, count, kind, &hits);
        double rates[64];
        for (int r = 0; r < repeats && r < 64; r++) rates[r] = pass(scene, rays, count, kind, &hits);
        int n = repeats < 64 ? repeats : 64;
        qsort(rates, n, sizeof rates[0], by_value);
        printf("%s: %.3f M rays/s (%zu hit)\n", names[kind], rates[n / 2] / 1e6, hits);
    }
    return 0;
}
