/* The ArduPilot JSON physics protocol's floor, for `python -m bench flights`: a UDP responder that answers
 * every servo packet with one constant state (at rest, level), its timestamp advancing one frame per new
 * frame_count, and nothing else: no model, no recording. Usage: json_bare PORT SECONDS */
#include <arpa/inet.h>
#include <netinet/in.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char **argv) {
    if (argc != 3) {
        fprintf(stderr, "usage: json_bare PORT SECONDS\n");
        return 2;
    }
    int fd = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in me = {0};
    me.sin_family = AF_INET;
    me.sin_port = htons((uint16_t)atoi(argv[1]));
    me.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (bind(fd, (struct sockaddr *)&me, sizeof me) != 0) {
        perror("bind");
        return 1;
    }
    double stop = now() + atof(argv[2]), t = 0.0;
    uint32_t last = 0;
    int first = 1;
    struct timeval tv = {0, 200000};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    char buf[512], reply[512];
    while (now() < stop) {
        struct sockaddr_in peer;
        socklen_t len = sizeof peer;
        ssize_t n = recvfrom(fd, buf, sizeof buf, 0, (struct sockaddr *)&peer, &len);
        if (n != 40 && n != 72)
            continue;
        uint16_t rate;
        uint32_t count;
        memcpy(&rate, buf + 2, 2);
        memcpy(&count, buf + 4, 4);
        if (rate == 0)
            continue;
        if (first || count > last)
            t += first ? 0.0 : (count - last) / (double)rate;
        first = 0;
        last = count;
        int m = snprintf(reply, sizeof reply,
                         "\n{\"timestamp\":%.9f,\"imu\":{\"gyro\":[0.0,0.0,0.0],\"accel_body\":[0.0,0.0,-9.80665]},"
                         "\"position\":[0.0,0.0,0.0],\"velocity\":[0.0,0.0,0.0],\"quaternion\":[1.0,0.0,0.0,0.0]}\n",
                         t);
        sendto(fd, reply, (size_t)m, 0, (struct sockaddr *)&peer, len);
    }
    return 0;
}
