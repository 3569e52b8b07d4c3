/* libFuzzer target: the scene-file parser of the runner (examples/runner/ini.h)
   and the scene validation, exactly as `build/ibm check` uses them. Any bytes
   must give a parsed scene or an error message, never a crash or a sanitizer
   report. The parser reads files, so each input goes through a temporary
   file. Run with -close_fd_mask=2 to silence the parser's messages. */
#define _POSIX_C_SOURCE 200809L
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <unistd.h>
#include "../../examples/runner/ini.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    static char path[64] = "";
    rn_scene s;
    rn_origin o;
    FILE *f;
    if (!path[0]) /* in memory where the system has it: a disk file per input is slow */
        snprintf(path, sizeof path, "%s/ibm_fuzz_scene_%ld.ini", access("/dev/shm", W_OK) == 0 ? "/dev/shm" : "/tmp", (long)getpid());
    f = fopen(path, "wb");
    if (!f) return 0;
    if (size) fwrite(data, 1, size, f);
    fclose(f);
    rn_scene_defaults(&s, &o);
    if (rn_parse_file(path, &s, &o) == 0) (void)rn_scene_validate(&s, &o, path);
    return 0;
}
