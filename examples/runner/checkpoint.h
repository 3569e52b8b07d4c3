/* runner/checkpoint.h - files that survive a kill at any moment.

   A checkpoint is written whole or not at all: the bytes go to NAME.tmp,
   which is fsync'ed and renamed over NAME (rename is atomic in POSIX), then
   the directory is fsync'ed so that the rename itself is on disk. A reader
   therefore sees the old checkpoint or the new one, never a mixture. The
   output files that grow by appending (stats.csv, detachment.csv, the dump)
   are fsync'ed before the checkpoint that records their lengths, so the
   recorded lengths never exceed what is on disk.

   Part of examples/ibm.c (one translation unit). */
#ifndef RN_CHECKPOINT_H
#define RN_CHECKPOINT_H

#include <stdio.h>
#include <string.h>
#include <errno.h>
#include <fcntl.h>
#include <unistd.h>
#include <sys/stat.h>
#include <sys/types.h>

/* buf[0..n) into dir/name atomically. Returns 0, or -1 with errno set and
   the path that failed in what (at least 800 bytes). */
static int rn_write_atomic(const char *dir, const char *name, const void *buf, size_t n, char *what)
{
    char tmp[800], final[800];
    const unsigned char *p = (const unsigned char *)buf;
    int fd, e;
    snprintf(tmp, sizeof tmp, "%s/%s.tmp", dir, name);
    snprintf(final, sizeof final, "%s/%s", dir, name);
    snprintf(what, 800, "%s", tmp);
    fd = open(tmp, O_WRONLY | O_CREAT | O_TRUNC, 0666);
    if (fd < 0) return -1;
    while (n > 0) {
        ssize_t w = write(fd, p, n);
        if (w < 0) {
            if (errno == EINTR) continue;
            e = errno; close(fd); unlink(tmp); errno = e;
            return -1;
        }
        p += w;
        n -= (size_t)w;
    }
    if (fsync(fd) != 0) { e = errno; close(fd); unlink(tmp); errno = e; return -1; }
    if (close(fd) != 0) { e = errno; unlink(tmp); errno = e; return -1; }
    snprintf(what, 800, "%s", final);
    if (rename(tmp, final) != 0) { e = errno; unlink(tmp); errno = e; return -1; }
    snprintf(what, 800, "%s", dir);
    fd = open(dir, O_RDONLY);
    if (fd < 0) return -1;
    if (fsync(fd) != 0 && errno != EINVAL) { e = errno; close(fd); errno = e; return -1; }
    close(fd);
    return 0;
}

/* Everything written to f is on disk. */
static int rn_sync_file(FILE *f)
{
    if (!f) return 0;
    if (fflush(f) != 0) return -1;
    return fsync(fileno(f)) == 0 || errno == EINVAL ? 0 : -1;
}

/* Size of a file in bytes, -1 if it does not exist (or is not a file). */
static long long rn_file_size(const char *path)
{
    struct stat st;
    if (stat(path, &st) != 0 || !S_ISREG(st.st_mode)) return -1;
    return (long long)st.st_size;
}

#endif /* RN_CHECKPOINT_H */
