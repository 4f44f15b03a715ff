/* A vsc-robot controller node in C: the wire protocol of docs/node_protocol.md over plain TCP
 * (rawtcp://), with nothing but the BSD socket API and the C library.
 *
 * The law: hold the first measured pose with a PD on measured positions only,
 *     tau_i = kp_i (q_ref_i - q_i) - kd_i ((q_i - q_prev_i) / h),   q_ref = q_meas at step 0,
 * evaluated in exactly this order (tests/test_node.py runs the same arithmetic in Python in the
 * simulator's process and expects the same run bit for bit; build with -ffp-contract=off).
 *
 * usage: node PORT N_JOINTS CONTROL_DT SCENARIO_HASH_HEX|any KP KD [SESSIONS]
 * Serves one simulator at a time on 127.0.0.1:PORT; exits after SESSIONS sessions (default 1).
 * Assumes a little-endian host (the wire is little-endian; x86-64 and arm64 are).
 */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#define MAX_JOINTS 64
enum { HELLO = 1, WELCOME = 2, REFUSE = 3, SENSOR = 4, COMMAND = 5, ERROR_ = 6, BYE = 7 };

static int read_full(int fd, void *buf, size_t n) {
    size_t got = 0;
    while (got < n) {
        ssize_t r = read(fd, (char *)buf + got, n - got);
        if (r <= 0) return -1;
        got += (size_t)r;
    }
    return 0;
}

static int write_full(int fd, const void *buf, size_t n) {
    size_t done = 0;
    while (done < n) {
        ssize_t w = write(fd, (const char *)buf + done, n - done);
        if (w <= 0) return -1;
        done += (size_t)w;
    }
    return 0;
}

/* One record: u32 little-endian length, then the record. Returns its length or -1. */
static long read_record(int fd, unsigned char *buf, size_t cap) {
    uint32_t len;
    if (read_full(fd, &len, 4) != 0 || len > cap) return -1;
    if (read_full(fd, buf, len) != 0) return -1;
    return (long)len;
}

static int write_record(int fd, const unsigned char *rec, uint32_t len) {
    if (write_full(fd, &len, 4) != 0) return -1;
    return write_full(fd, rec, len);
}

static void header(unsigned char *rec, uint16_t kind) {
    uint16_t version = 1;
    memcpy(rec, "VSCN", 4);
    memcpy(rec + 4, &version, 2);
    memcpy(rec + 6, &kind, 2);
}

static int refuse(int fd, uint32_t code, const char *msg) {
    unsigned char rec[264];
    memset(rec, 0, sizeof rec);
    header(rec, REFUSE);
    memcpy(rec + 8, &code, 4);
    strncpy((char *)rec + 16, msg, 247);
    fprintf(stderr, "node_c: refused a simulator: %s\n", msg);
    return write_record(fd, rec, sizeof rec);
}

static uint64_t now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000ull + (uint64_t)ts.tv_nsec;
}

static void session(int fd, uint32_t n, double h, const unsigned char *hash, int check_hash, double kp, double kd) {
    unsigned char in[64 + 8 * MAX_JOINTS * 2], out[264];
    double q_ref[MAX_JOINTS], q_prev[MAX_JOINTS];
    long len = read_record(fd, in, sizeof in);
    uint16_t kind, version;
    if (len < 8 || memcmp(in, "VSCN", 4) != 0) { fprintf(stderr, "node_c: garbage instead of HELLO\n"); return; }
    memcpy(&version, in + 4, 2);
    memcpy(&kind, in + 6, 2);
    if (kind != HELLO || len != 64) { fprintf(stderr, "node_c: expected a 64-byte HELLO\n"); return; }
    if (version != 1) { refuse(fd, 1, "protocol version: this node speaks version 1"); return; }
    uint32_t hn, mode;
    double hdt;
    memcpy(&hn, in + 8, 4);
    memcpy(&mode, in + 12, 4);
    memcpy(&hdt, in + 16, 8);
    if (hn != n) { refuse(fd, 2, "joint count differs from the C node's"); return; }
    if (hdt != h) { refuse(fd, 3, "control period differs from the C node's"); return; }
    if (check_hash && memcmp(in + 32, hash, 32) != 0) { refuse(fd, 4, "scenario hash differs from the C node's"); return; }
    /* WELCOME: 168 bytes, no signals */
    memset(out, 0, sizeof out);
    header(out, WELCOME);
    uint32_t zero = 0;
    memcpy(out + 8, &n, 4);
    memcpy(out + 12, &zero, 4);
    memcpy(out + 16, &h, 8);
    memcpy(out + 24, in + 32, 32);
    strncpy((char *)out + 56, "C PD node (examples/node_c)", 64);
    if (write_record(fd, out, 168) != 0) return;
    fprintf(stderr, "node_c: session started (mode %u)\n", mode);
    uint64_t expected = 0;
    for (;;) {
        len = read_record(fd, in, sizeof in);
        if (len < 8) { fprintf(stderr, "node_c: the simulator went away at step %llu\n", (unsigned long long)expected); return; }
        memcpy(&kind, in + 6, 2);
        if (kind == BYE) { fprintf(stderr, "node_c: session ended after %llu steps\n", (unsigned long long)expected); return; }
        if (kind != SENSOR || len != 32 + 8 * (long)n) { fprintf(stderr, "node_c: unexpected record\n"); return; }
        uint64_t t_in = now_ns(), step;
        memcpy(&step, in + 8, 8);
        unsigned char cmd[24 + 8 * MAX_JOINTS];
        header(cmd, COMMAND);
        memcpy(cmd + 8, &step, 8);
        for (uint32_t i = 0; i < n; i++) {
            double q, tau;
            memcpy(&q, in + 32 + 8 * i, 8);
            if (step == 0) { q_ref[i] = q; q_prev[i] = q; }
            tau = kp * (q_ref[i] - q) - kd * ((q - q_prev[i]) / h);
            q_prev[i] = q;
            memcpy(cmd + 24 + 8 * i, &tau, 8);
        }
        uint64_t compute = now_ns() - t_in;
        memcpy(cmd + 16, &compute, 8);
        if (write_record(fd, cmd, 24 + 8 * n) != 0) return;
        expected = step + 1;
    }
}

int main(int argc, char **argv) {
    if (argc < 7) {
        fprintf(stderr, "usage: %s PORT N_JOINTS CONTROL_DT SCENARIO_HASH_HEX|any KP KD [SESSIONS]\n", argv[0]);
        return 2;
    }
    int port = atoi(argv[1]);
    uint32_t n = (uint32_t)atoi(argv[2]);
    double h = strtod(argv[3], NULL), kp = strtod(argv[5], NULL), kd = strtod(argv[6], NULL);
    int sessions = argc > 7 ? atoi(argv[7]) : 1;
    unsigned char hash[32];
    int check_hash = strcmp(argv[4], "any") != 0;
    if (n < 1 || n > MAX_JOINTS) { fprintf(stderr, "node_c: N_JOINTS must be in 1..%d\n", MAX_JOINTS); return 2; }
    if (check_hash) {
        if (strlen(argv[4]) != 64) { fprintf(stderr, "node_c: SCENARIO_HASH_HEX must be 64 hex digits\n"); return 2; }
        for (int i = 0; i < 32; i++) {
            unsigned int b;
            if (sscanf(argv[4] + 2 * i, "%2x", &b) != 1) { fprintf(stderr, "node_c: bad hash\n"); return 2; }
            hash[i] = (unsigned char)b;
        }
    }
    int ls = socket(AF_INET, SOCK_STREAM, 0), one = 1;
    setsockopt(ls, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    struct sockaddr_in addr;
    memset(&addr, 0, sizeof addr);
    addr.sin_family = AF_INET;
    addr.sin_port = htons((uint16_t)port);
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (bind(ls, (struct sockaddr *)&addr, sizeof addr) != 0 || listen(ls, 4) != 0) { perror("node_c: bind"); return 2; }
    printf("node_c: serving on rawtcp://127.0.0.1:%d (%u joints, h = %g s)\n", port, n, h);
    fflush(stdout);
    for (int s = 0; s < sessions; s++) {
        int fd = accept(ls, NULL, NULL);
        if (fd < 0) continue;
        setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        session(fd, n, h, hash, check_hash, kp, kd);
        close(fd);
    }
    close(ls);
    return 0;
}
