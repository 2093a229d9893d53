// Host jitter probe: one spinning thread per virtual CPU reads the clock in a tight loop for
// SECONDS and counts the gaps longer than 5 us by length (time the thread did not run: the
// host or the guest kernel took the CPU). Shows how often, and for how long, a thread of a
// two-thread step is held up while the other waits.
//   usage: gcc -O2 -pthread -o /tmp/gaps ci/bench/gaps.c && /tmp/gaps [SECONDS=5] [THREADS=2]
#define _GNU_SOURCE
#include <pthread.h>
#include <sched.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
static double secs = 5;
static double now(){struct timespec t;clock_gettime(CLOCK_MONOTONIC,&t);return t.tv_sec+t.tv_nsec*1e-9;}
void* run(void* arg){
  long cpu=(long)arg; cpu_set_t s; CPU_ZERO(&s); CPU_SET(cpu,&s); sched_setaffinity(0,sizeof s,&s);
  double t0=now(), last=t0, lost[6]={0}; long cnt[6]={0}; double th[6]={5e-6,25e-6,40e-6,60e-6,100e-6,1e9};
  while(1){ double t=now(); double g=t-last; last=t; if(t-t0>secs)break;
    if(g>5e-6){ for(int k=0;k<5;k++) if(g<th[k+1]){cnt[k]++;lost[k]+=g;break;} } }
  printf("cpu%ld: ",cpu); const char* nm[]={"5-25us","25-40us","40-60us","60-100us",">100us"};
  double tot=0; for(int k=0;k<5;k++){printf("%s n=%ld lost=%.4fs  ",nm[k],cnt[k],lost[k]);tot+=lost[k];}
  printf("total lost %.2f%%\n",100*tot/secs); return 0;}
int main(int c,char**v){ if(c>1)secs=atof(v[1]); int n=c>2?atoi(v[2]):2; pthread_t t[2];
  for(long i=0;i<n;i++)pthread_create(&t[i],0,run,(void*)i); for(int i=0;i<n;i++)pthread_join(t[i],0);}
